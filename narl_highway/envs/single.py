"""``narl-single-v0``: one controlled intersection, for quick experiments.

Default scenario: the 1x1 grid (one 4-way intersection, 2 lanes per approach, fringe
arms; built with SUMO's netgenerate on first use and cached). Any one-intersection
scenario can be passed as ``config={"scenario": ...}`` (a name, folder or Scenario).
"""
from __future__ import annotations

from .base import NarlEnv


class SingleIntersectionEnv(NarlEnv):
    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update({
            "scenario": "grid-1x1",  # one 4-way intersection
        })
        return cfg
