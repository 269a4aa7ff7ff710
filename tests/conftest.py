"""Test-session set-up: the optimum cache goes to a scratch folder seeded from ``results/``, and the longest
tests start first.

Tests then never write solver results for their random cells into the checkout,
yet reuse the committed cache of the bundled scenarios. Under ``pytest -n auto`` the
workers share the tests out in collection order, so a minute-long test collected
last would run alone at the end; the longest ones are moved to the front instead,
where they start side by side and the short tests fill in around them.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
if "MPCBENCH_OPTIMUM_CACHE" not in os.environ:
    _scratch = Path(tempfile.mkdtemp(prefix="mpcbench-optimum-cache-"))
    _committed = Path(__file__).resolve().parent.parent / "results" / "optimum-cache"
    if _committed.is_dir():
        shutil.copytree(_committed, _scratch, dirs_exist_ok=True)
    os.environ["MPCBENCH_OPTIMUM_CACHE"] = str(_scratch)

# the tests of a minute or more on 2 cores (``pytest --durations=30``), longest first; a test marked ``slow``
# also goes to the front
LONGEST_FIRST = (
    "test_run_all_quick_end_to_end",
    "test_ray_sweep_killed_with_sigkill_then_resumed_matches_an_uninterrupted_local_run",
    "test_sweep_resumes_redoes_truncated_and_writes_report",
    "test_sigkill_mid_sweep_then_resume_matches_uninterrupted_run",
    "test_keep_best_keeps_the_best_logged_evaluation",
    "test_heuristic_schedule_is_reported_and_played",
    "test_play_out_keeps_the_certificate_without_the_cache",
    "test_larger_k_are_abandoned_when_cp_sat_runs_out_below_the_heuristic",
    "test_a_windowed_reference_replays_from_its_stored_play",
    "test_best_known_is_at_least_every_rule_and_of_one_kind",
    "test_no_play_above_window_bound_on_random_6_station_cells",
    "test_sample_gives_every_seed_and_the_suites_interval",
    "test_sample_defaults_to_ten_seeds",
    "test_cpsat_agrees_with_exact",
    "test_throughput_figure_has_a_panel_per_scenario_and_stays_readable",
    "test_every_figure_of_the_report_is_at_most_1560_px_wide",
    "test_no_rule_exceeds_the_simple_bounds",
    "test_random_cells_agree",
    "test_the_budget_is_deterministic",
    "test_no_rule_or_random_play_above_the_window_bound",
)


@pytest.fixture(autouse=True)
def _sigint_as_at_a_terminal() -> None:
    """Every test starts with SIGINT handled by Python's default handler and unblocked in the main thread, as a
    command started from a shell has it: a blocked or ignored SIGINT is inherited by the processes a test starts
    (its Ctrl-C tests), and one test of a pytest worker could otherwise leave either behind for the next."""
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _start_rank(item: pytest.Item) -> int:
    name = getattr(item, "originalname", item.name)
    if name in LONGEST_FIRST:
        return LONGEST_FIRST.index(name)
    return len(LONGEST_FIRST) if item.get_closest_marker("slow") else len(LONGEST_FIRST) + 1


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The longest tests first (a stable sort: the others keep their order)."""
    items.sort(key=_start_rank)
