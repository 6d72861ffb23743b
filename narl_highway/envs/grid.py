"""``narl-grid-v0``: a synthetic ``rows x cols`` arterial grid of 4-way intersections.

The grid size is ``config["grid"] = {"rows": R, "cols": C}`` (1..64 each); the scenario
``grid-RxC`` is built with SUMO's netgenerate on first use and cached (see
:mod:`narl_highway.scenarios.grid`). Setting ``scenario`` explicitly overrides the grid
section.
"""
from __future__ import annotations

from .base import NarlEnv
from .config import ConfigError


class GridEnv(NarlEnv):
    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update({
            "scenario": None,  # None: 'grid-{rows}x{cols}' from the grid section
            "grid": {
                "rows": 3,  # intersections per column
                "cols": 3,  # intersections per row
            },
        })
        return cfg

    def _validate_config(self) -> None:
        for key in ("rows", "cols"):
            v = self.config["grid"][key]
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 64:
                raise ConfigError(f"config key 'grid.{key}' must be an integer in [1, 64], got {v!r}")

    def _scenario_source(self):
        if self.config["scenario"] is not None:
            return self.config["scenario"]
        return f"grid-{self.config['grid']['rows']}x{self.config['grid']['cols']}"
