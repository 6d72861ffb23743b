"""Scenario data: the built-in Colorado Springs scenario and synthetic arterial grids.

A scenario on disk is a folder with a ``scenario.json`` naming a signalized and an
unsignalized SUMO net (plain or gzipped), a demand table (``demand.csv``), the
controlled junction ids, provenance, license and default run settings.

- :data:`BUILTIN_DIR` / :func:`builtin_scenario_dir` for the scenarios shipped here
  (``colorado_springs``, built by ``python -m narl_highway.scenarios.build_colorado``).
- :func:`ensure_grid` builds an ``rows x cols`` grid once and caches it;
  :func:`narl_highway.scenarios.grid.build_grid` builds one into any folder.

Importing this package is cheap: no SUMO tool, sumolib or environment variable is
touched until a function is called.
"""
from __future__ import annotations

import json
from pathlib import Path

BUILTIN_DIR: Path = Path(__file__).resolve().parent
"""Folder holding the built-in scenario folders."""

BUILTIN_SCENARIOS: tuple[str, ...] = ("colorado_springs",)

__all__ = ["BUILTIN_DIR", "BUILTIN_SCENARIOS", "builtin_scenario_dir", "default_cache_dir", "ensure_grid", "build_grid"]


def builtin_scenario_dir(name: str) -> Path | None:
    """Folder of a built-in scenario (``"colorado_springs"``), or None if unknown or not built."""
    if name not in BUILTIN_SCENARIOS:
        return None
    folder = BUILTIN_DIR / name
    return folder if (folder / "scenario.json").is_file() else None


def default_cache_dir() -> Path:
    """``~/.cache/narl_highway/scenarios`` (resolved when called, not at import)."""
    return Path.home() / ".cache" / "narl_highway" / "scenarios"


def ensure_grid(rows: int, cols: int, cache_dir: str | Path | None = None) -> Path:
    """Folder of the default ``rows x cols`` grid scenario, built on first use.

    Cached as ``<cache_dir>/grid-RxC`` (``cache_dir`` defaults to
    :func:`default_cache_dir`). A cached folder is reused when its ``scenario.json`` was
    written by the current grid builder version with default parameters and all its files
    are present; otherwise it is rebuilt. Safe against concurrent callers: each builds in
    its own temporary folder and renames it into place.
    """
    from . import grid

    grid.check_size(rows, cols)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = cache / f"grid-{int(rows)}x{int(cols)}"
    if _grid_cache_ok(target, grid, rows, cols):
        return target
    try:
        return grid.build_grid(rows, cols, target)
    except OSError:
        # another process renamed its build into place at the same moment: use it if complete
        if _grid_cache_ok(target, grid, rows, cols):
            return target
        raise


def _grid_cache_ok(folder: Path, grid, rows: int, cols: int) -> bool:
    meta_path = folder / "scenario.json"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    info = meta.get("grid", {})
    if (info.get("builder_version") != grid.BUILDER_VERSION or info.get("rows") != int(rows)
            or info.get("cols") != int(cols) or info.get("parameters") != grid.default_parameters()):
        return False
    return all((folder / meta.get(k, "")).is_file() for k in ("signalized_net", "unsignalized_net", "demand"))


def __getattr__(name: str):
    if name == "build_grid":  # lazy: importing the package must not pull in sumolib
        from .grid import build_grid

        return build_grid
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
