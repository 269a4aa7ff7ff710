"""Fig. 5 of the paper: the learning curves of its PPO for 2, 4 and 6 parallel environments.

Each training seed stops on its own (the convergence criterion, at most its episode budget), so a mean over
the seeds still running at an episode would, late in a panel, be the mean of one or two runs. Here every
seed's curve is drawn (faint), the aggregate is over all seeds at every episode with each stopped seed
carried at its final level (:func:`summarize_curves`), the stop points are marked, and a strip under each
panel counts the seeds still training at every episode. The curves come from the store
(:func:`mpcbench.figures.kept_curves`); drawing is all this module does.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.lines import Line2D

from .figure_style import MAX_WIDTH_IN, save

__all__ = ["FINAL_LEVEL_EPISODES", "CurveSummary", "draw_learning_curves", "seed_curve", "summarize_curves"]

FINAL_LEVEL_EPISODES = 10  # a stopped seed's final level: the mean of its last this-many episode scores


def seed_curve(frames: list[pd.DataFrame]) -> pd.Series:
    """One training seed's score per episode: the mean trajectory reward over its environments (the score the
    paper's convergence criterion reads), indexed by episode."""
    df = pd.concat([f[["episode", "reward"]] for f in frames], ignore_index=True)
    return df.groupby("episode")["reward"].mean().sort_index()


@dataclass(frozen=True)
class CurveSummary:
    """The seeds of one panel over the longest seed's episodes ``1..E``: ``aggregate`` is the mean over every
    seed at each episode, a seed that has stopped counting at its final level (the mean of its last
    :data:`FINAL_LEVEL_EPISODES` scores); ``running`` the seeds still training at each episode; ``stops`` each
    seed's last episode and final level, in the order given."""

    episodes: np.ndarray
    aggregate: np.ndarray
    running: np.ndarray
    stops: tuple[tuple[int, float], ...]

    @property
    def last_episodes(self) -> tuple[int, ...]:
        """Each seed's last episode."""
        return tuple(e for e, _ in self.stops)


def summarize_curves(curves: list[pd.Series], tail: int = FINAL_LEVEL_EPISODES) -> CurveSummary:
    """:class:`CurveSummary` of the seeds' curves (:func:`seed_curve`)."""
    last = tuple(int(c.index.max()) for c in curves)
    end = max(last)
    episodes = np.arange(1, end + 1)
    levels = [float(c.iloc[-tail:].mean()) for c in curves]
    filled = np.vstack(
        [c.reindex(episodes).ffill().to_numpy() for c in curves]
    )  # a gap inside a curve repeats its previous score
    for i, (n, level) in enumerate(zip(last, levels, strict=True)):
        filled[i, n:] = level
    running = np.array([sum(n >= e for n in last) for e in episodes])
    stops = tuple(zip(last, levels, strict=True))
    return CurveSummary(episodes, np.nanmean(filled, axis=0), running, stops)


def _panel_title(tag: str, n_env: int, s: CurveSummary, note: str | None) -> str:
    k = len(s.last_episodes)
    lo, hi = min(s.last_episodes), max(s.last_episodes)
    stopped = f"all ran {hi} episodes" if lo == hi else f"stopped at episodes {lo}-{hi}"
    return f"({tag}) $n_{{env}} = {n_env}$: {k} seeds\n{stopped}" + (f"\n{note}" if note else "")


def draw_learning_curves(
    groups: dict[int, list[list[pd.DataFrame]]], stem: Path, title: str, reached: dict[int, str] | None = None
) -> list[Path]:
    """``groups``: number of environments -> per training seed its curve frames (episode, env, reward), one per
    environment; ``reached``: per number of environments a note for its panel's title (how many of its seeds'
    greedy policies reach the optimum from the empty cell). One panel per number of environments, with the
    strip of seeds still training under it."""
    keys = [n for n in sorted(groups) if any(groups[n])]
    if not keys:
        raise ValueError("no learning curves to draw")
    fig, axes = plt.subplots(
        2,
        len(keys),
        figsize=(min(MAX_WIDTH_IN, 3.4 * len(keys)), 4.2),
        sharex="col",
        squeeze=False,
        gridspec_kw={"height_ratios": [4, 1]},
        layout="constrained",  # within the figure's width: a tight bounding box then adds nothing
    )
    seed_colour, stop_colour = "#4a78b0", "#c22"
    for j, (n, tag) in enumerate(zip(keys, "abcdefgh", strict=False)):
        ax, strip = axes[0][j], axes[1][j]
        curves = [seed_curve(run) for run in groups[n] if run]
        s = summarize_curves(curves)
        for c in curves:
            ax.plot(c.index, c.to_numpy(), color=seed_colour, lw=0.6, alpha=0.35)
        ax.plot(s.episodes, s.aggregate, color="black", lw=1.5)
        ax.plot([e for e, _ in s.stops], [v for _, v in s.stops], "x", color=stop_colour, ms=5, mew=1.2)
        ax.set_title(_panel_title(tag, n, s, (reached or {}).get(n)), fontsize=8.5)
        ax.grid(alpha=0.3)
        strip.step(s.episodes, s.running, where="post", color="#444", lw=1.0)
        strip.set_ylim(0, len(curves) + 0.8)
        strip.set_yticks([0, len(curves)])
        strip.set_xlabel("episode")
        strip.grid(alpha=0.3)
        strip.set_xlim(0, s.episodes[-1] + 1)
    axes[0][0].set_ylabel("reward per episode\n(mean over its environments)", fontsize=8)
    axes[1][0].set_ylabel("seeds\ntraining", fontsize=8)
    handles = [
        Line2D([], [], color=seed_colour, lw=0.8, alpha=0.6, label="one training seed"),
        Line2D(
            [],
            [],
            color="black",
            lw=1.5,
            label=f"mean of all seeds (a stopped seed at its final level: its last {FINAL_LEVEL_EPISODES} episodes)",
        ),
        Line2D([], [], color=stop_colour, marker="x", ls="none", label="where a seed stopped training"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=7.5, frameon=False)
    fig.suptitle(title)
    return save(fig, stem)
