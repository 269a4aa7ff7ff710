"""The optimum's cache: one JSON file per (cell, settings), a windowed reference's play beside it.

An entry is ``<content hash>-<settings key>.json`` (:attr:`~.settings.SolveSettings.key`) holding
:meth:`mpcbench.records.OptimumResult.to_dict`, written atomically (a temporary file, then
:func:`os.replace`); a windowed reference's play is ``<entry>.play.json`` next to it, and the entry names it by
file name. By default the user's cache (:func:`mpcbench.resources.user_cache_dir`) is read and written, and the
bundled, read-only cache is read after it; an explicit folder is the only one read and written. An entry of
other settings or versions is never reused: its key differs, and one read under a key it does not match (a
file renamed by hand) is ignored, so the cell is solved again.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

from mpcbench.atomic import write_json_atomic
from mpcbench.records import OptimumResult, ReferenceKind
from mpcbench.resources import bundled_cache_dir, user_cache_dir
from mpcbench.scenario import Scenario, resolve_scenario

from .play import save_play
from .settings import SolveSettings
from .windowed import WindowedResult

__all__ = ["PLAY_SUFFIX", "CacheDirs", "cached_optimum"]

PLAY_SUFFIX = ".play.json"


def _play_path(entry: Path) -> Path:
    """The stored play of a cache entry: the same stem, ``.play.json``."""
    return entry.with_name(entry.name[: -len(".json")] + PLAY_SUFFIX)


@dataclass(frozen=True)
class CacheDirs:
    """The folder results are written to, and the folders read, in order."""

    write: Path
    read: tuple[Path, ...]

    @classmethod
    def of(cls, cache_dir: str | os.PathLike[str] | None) -> CacheDirs:
        """An explicit ``cache_dir`` alone, else the user's cache and then the bundled, read-only one."""
        if cache_dir is not None:
            return cls(Path(cache_dir), (Path(cache_dir),))
        user = user_cache_dir()
        return cls(user, (user, bundled_cache_dir()))

    @staticmethod
    def entry(folder: Path, sc: Scenario, settings: SolveSettings) -> Path:
        return folder / f"{sc.content_hash}-{settings.key}.json"

    def find(self, sc: Scenario, settings: SolveSettings) -> tuple[OptimumResult, Path] | None:
        """The first entry of ``sc`` and ``settings`` in the folders read, and its path; None when there is none."""
        for folder in self.read:
            path = self.entry(folder, sc, settings)
            res = read_entry(path, sc.content_hash, settings)
            if res is not None:
                return res, path
        return None

    def store(
        self, sc: Scenario, settings: SolveSettings, res: OptimumResult, play: WindowedResult | None
    ) -> OptimumResult:
        """Write ``res`` (and the windowed reference's ``play``) to the write folder; the result as read back
        (its play the stored file's path)."""
        path = self.entry(self.write, sc, settings)
        if play is not None:
            stored = save_play(_play_path(path), sc, play)
            res = replace(res, windowed=replace(res.windowed, play=str(stored)))
        named = res  # the entry names its play by file name (everywhere: the certificate too), no machine path
        if res.windowed.play is not None:
            named = replace(res, windowed=replace(res.windowed, play=Path(res.windowed.play).name))
        write_json_atomic(path, named.to_dict())
        return res

    def plays(self, sc: Scenario) -> Iterator[Path]:
        """Every stored play of ``sc``'s content hash in the folders read (of any settings)."""
        for folder in self.read:
            yield from sorted(folder.glob(f"{sc.content_hash}-*{PLAY_SUFFIX}"))

    def entries(self, sc: Scenario) -> Iterator[Path]:
        """Every entry file of ``sc``'s content hash in the folders read (of any settings)."""
        for folder in self.read:
            yield from (p for p in sorted(folder.glob(f"{sc.content_hash}-*.json")) if not p.name.endswith(PLAY_SUFFIX))


def read_entry(path: Path, content_hash: str, settings: SolveSettings | None = None) -> OptimumResult | None:
    """The entry at ``path`` when it is of ``content_hash``, of this solver's versions and (when given) of
    ``settings``, with a windowed reference's play the path of its file as found; None when missing, corrupt,
    of another layout or version (solve again), or a windowed reference whose play file is missing."""
    if not path.is_file():
        return None
    try:
        res = OptimumResult.from_dict(json.loads(path.read_text(encoding="utf-8")))
        solved_with = SolveSettings.from_dict(res.settings)
    except (OSError, ValueError, TypeError, KeyError):
        return None
    if res.content_hash != content_hash or (settings is not None and solved_with != settings):
        return None
    if res.kind is ReferenceKind.WINDOWED:
        play = _play_path(path)
        if not play.is_file():
            return None
        res = replace(res, windowed=replace(res.windowed, play=str(play)))
    return res


def cached_optimum(scenario: Scenario | str, cache_dir: str | os.PathLike[str] | None = None) -> OptimumResult | None:
    """The cached result of the scenario's content hash, if any (never solves). With several cached settings,
    the proven result first, then the highest reference value."""
    sc = resolve_scenario(scenario)
    found = [r for p in CacheDirs.of(cache_dir).entries(sc) if (r := read_entry(p, sc.content_hash)) is not None]
    if not found:
        return None
    best = max(found, key=lambda r: (r.proven, r.pph or 0.0))
    return best if best.scenario == sc.name else replace(best, scenario=sc.name)
