"""The reference stage: the window bound and, where the cyclic stage proved nothing, the windowed search
(docs/spec.md section 5, "Cells too large to prove").

On a deterministic cell whose value is not proven, the windowed search (:mod:`.windowed`) looks for a stored,
replayable play with a higher windowed PPH than the certified cycle. Its result is taken, in this order, from
a play of the same search already stored in the cache (replayed to its value first: the search is
deterministic, so that is its result), from the search running in a second process (:mod:`.background`), or
from the search run here. The stage never reads the cyclic stage's value, so both can run side by side.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

from mpcbench import relaxation
from mpcbench.records import RuleScores, WindowedStage
from mpcbench.scenario import Scenario

from .background import BackgroundSearch
from .cache import CacheDirs
from .play import load_play, replay_actions
from .settings import SolveSettings
from .windowed import WindowedResult, stored_search, windowed_search

__all__ = ["ReferenceStage", "stored_windowed", "windowed_stage"]

ReferenceStage = tuple[WindowedStage, float | None, RuleScores, WindowedResult | None, tuple[str, ...]]


def stored_windowed(sc: Scenario, settings: SolveSettings, dirs: CacheDirs | None) -> WindowedResult | None:
    """The windowed search's result for ``sc`` and the budget and seed of ``settings`` from a play stored in the
    cache (an entry of other settings, e.g. of an older bound version: the search does not depend on the
    bounds), if one is there and replays to its PPH; None otherwise."""
    for path in () if dirs is None else dirs.plays(sc):
        try:
            play = load_play(path, sc)
        except (OSError, ValueError, KeyError, TypeError):
            continue
        found = stored_search(play, settings.windowed_budget, settings.seed)
        try:
            if found is not None and replay_actions(sc, found.actions) == found.pph:
                return found
        except ValueError:  # it does not replay: not a result of this cell
            continue
    return None


def _skipped(sc: Scenario, settings: SolveSettings, proven: bool) -> str:
    """Why the windowed search does not run ("" when it does)."""
    if not sc.deterministic:
        return "not run: a stochastic cell (its reference is the availability-adjusted bound)"
    if proven:
        return "not run: the cyclic stage proved its value optimal"
    if settings.windowed_budget <= 0:
        return "not run: a windowed budget of 0"
    return ""


def windowed_stage(
    sc: Scenario,
    settings: SolveSettings,
    proven: bool,
    say: Callable[[str], None],
    dirs: CacheDirs | None,
    search: WindowedResult | BackgroundSearch | None = None,
) -> ReferenceStage:
    """``(the windowed stage, the window bound, the rules' scores, the search's result, warnings)`` for a cell
    whose cyclic stage is done (``proven``: it proved its value). ``search``: its result already found (a
    stored play), or the search running in a second process; None: a stored play of the same search in
    ``dirs``, else the search here."""
    window_bound = None
    if sc.deterministic:
        say("window bound (LP)")
        window_bound = float(relaxation.window_bound_pph(sc))
    why = _skipped(sc, settings, proven)
    if why:
        return WindowedStage(None, why, budget=settings.windowed_budget), window_bound, RuleScores(), None, ()
    if isinstance(search, BackgroundSearch):
        say("windowed search: waiting for its process")
        wres = search.result()
    else:
        wres = search or stored_windowed(sc, settings, dirs)
        if wres is None:
            say(f"windowed search ({settings.windowed_budget} play equivalents)")
            wres = windowed_search(sc, budget=settings.windowed_budget, seed=settings.seed)
        else:
            say("windowed search: a stored play of the same search, replayed")
    msgs: tuple[str, ...] = ()
    if window_bound is not None and wres.pph > window_bound + 1e-9:
        msg = f"WINDOW BOUND BELOW A PLAY on {sc.name}: a play reaches {wres.pph:.1f}, bound {window_bound:.1f}"
        warnings.warn(msg, stacklevel=3)
        msgs = (msg,)
    stage = WindowedStage(
        pph=wres.pph,
        message=f"best play: {wres.source}, {wres.pph:.1f} PPH",
        source=wres.source,
        budget=settings.windowed_budget,
        evaluations=wres.evaluations,
        decisions=wres.decisions,
    )
    rules = RuleScores(dict(wres.rule_pph), wres.best_rule[0] if wres.rule_pph else None)
    return stage, window_bound, rules, wres, msgs
