"""The paper's published learned throughput, typed once, with where the paper gives it.

Mayer, Classen and Endisch (2021), "Modular production control using deep reinforcement learning:
proximal policy optimization", Table 4 ("Five parameter settings for generalization experiments"),
column "Learned PPH", and the paragraphs "Parameter set 1" to "Parameter set 5" under "PPO's
generalization capabilities for MPC" that discuss it. The report's Table 4 prints :data:`PUBLISHED`
in its "published" column beside what the suite measured (:mod:`mpcbench.report`); nothing else types
these numbers.

Page numbers: the paper's text the suite was built from carries no page numbers, so a source names the
table, column and paragraph, never a page.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PAPER", "PUBLISHED", "PublishedPPH", "published"]

PAPER = (
    "Mayer, Classen, Endisch (2021), Modular production control using deep reinforcement learning: "
    "proximal policy optimization"
)


@dataclass(frozen=True)
class PublishedPPH:
    """The learned PPH the paper publishes for one of its parameter sets.

    ``pph`` is the number as a number; ``printed`` as Table 4 prints it (``≈ 72``); ``source`` where it is
    and how the paper's text words it; ``approximate`` whether the paper gives it only as approximate."""

    scenario: str
    pph: float
    printed: str
    approximate: bool
    source: str


PUBLISHED: tuple[PublishedPPH, ...] = (
    PublishedPPH(
        "paper-set-1",
        72.0,
        "≈ 72",
        True,
        'Table 4, set 1, column "Learned PPH"; text (Parameter set 1): "the respective optimal throughput of '
        '72 products per hour (PPH)"',
    ),
    PublishedPPH(
        "paper-set-2",
        70.0,
        "≈ 70",
        True,
        'Table 4, set 2, column "Learned PPH"; text (Parameter set 2): "the agent finds a strategy leading to '
        '70 PPH, slightly below the optimum"',
    ),
    PublishedPPH(
        "paper-set-3",
        36.0,
        "≈ 36",
        True,
        'Table 4, set 3, column "Learned PPH"; text (Parameter set 3): "an optimal PPH of 36 in this setting, '
        'which is also reached by the agent"',
    ),
    PublishedPPH(
        "paper-set-4",
        36.0,
        "≈ 36",
        True,
        'Table 4, set 4, column "Learned PPH"; text (Parameter set 4): "a learned throughput of 36 PPH, being '
        'also the theoretical optimum"',
    ),
    PublishedPPH(
        "paper-set-5",
        72.0,
        "≈ 72",
        True,
        'Table 4, set 5, column "Learned PPH"; the text (Parameter set 5) gives no number, only in words: '
        '"A successful learning performance of the agent confirms this expectation"',
    ),
)


def published(scenario: str) -> PublishedPPH | None:
    """The paper's published learned PPH of ``scenario`` (a bundled ``paper-set-N``); None for any other cell."""
    return next((p for p in PUBLISHED if p.scenario == scenario), None)
