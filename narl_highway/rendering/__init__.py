"""Headless rendering: frames of the engine state (:mod:`.renderer`), rollout videos (:mod:`.video`).

pygame and highway-env are imported only when a renderer is created.
"""
from __future__ import annotations

from .geometry import LaneGeometry


def __getattr__(name: str):
    if name == "NetworkRenderer":
        from .renderer import NetworkRenderer

        return NetworkRenderer
    if name == "render_rollout":
        from .video import render_rollout

        return render_rollout
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["LaneGeometry", "NetworkRenderer", "render_rollout"]
