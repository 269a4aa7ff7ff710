"""The build configuration ships every package and the data a regular install needs.

`.ci/run` installs the wheel and runs it outside the checkout; this test catches the usual way that
breaks first: a new subpackage (a folder with ``__init__.py``) that the explicit package list of
``pyproject.toml`` does not name, so the wheel would lack it.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]


def _folder(package: str) -> Path:
    """The repository folder of a package, through the build's package-dir mapping."""
    mapping = CONFIG["package-dir"]
    parts = package.split(".")
    for n in range(len(parts), 0, -1):
        head = ".".join(parts[:n])
        if head in mapping:
            return ROOT / mapping[head] / Path(*parts[n:])
    return ROOT / Path(*parts)


def test_every_python_package_is_listed() -> None:
    found = set()
    for top, name in (("mpcbench", "mpcbench"), ("baselines", "mpcbench.baselines")):
        for init in (ROOT / top).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / top)
            found.add(".".join([name, *rel.parts]))
    listed = set(CONFIG["packages"])
    assert found <= listed, f"packages missing from pyproject.toml: {sorted(found - listed)}"
    for package in listed:
        assert (_folder(package) / "__init__.py").is_file(), f"{package}: no __init__.py at {_folder(package)}"


def test_package_data_covers_the_bundled_files() -> None:
    data = CONFIG["package-data"]
    for package, folder in (
        ("mpcbench.scenarios", "scenarios"),
        ("mpcbench.scenarios.families", "scenarios/families"),
        ("mpcbench.optimum_cache", "results/optimum-cache"),
        ("mpcbench.policies", "results/policies"),
    ):
        assert _folder(package) == ROOT / folder
        files = [p for p in (ROOT / folder).iterdir() if p.is_file() and p.name != "__init__.py"]
        assert files, folder
        for p in files:
            assert any(p.match(pattern) for pattern in data[package]), f"{p} is not package data of {package}"


def test_no_top_level_baselines_is_installed() -> None:
    assert "baselines" not in CONFIG["packages"]
    assert not any(p == "baselines" or p.startswith("baselines.") for p in CONFIG["packages"])
