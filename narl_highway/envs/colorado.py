"""``narl-colorado-v0``: the Colorado Springs arterial network of the NARL paper.

18 controlled intersections (the signalized junctions of the reference net), rush-hour
demand of about 12,000 veh/h derived from the reference route file; see
``scenarios/colorado_springs/README.md`` for provenance and the known signal-plan defect.
"""
from __future__ import annotations

from .base import NarlEnv


class ColoradoEnv(NarlEnv):
    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        cfg.update({
            "scenario": "colorado_springs",  # built-in scenario folder (or a path to a copy)
        })
        return cfg
