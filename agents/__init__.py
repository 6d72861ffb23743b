"""Agents: Rainbow DQN pieces shared by every RV policy.

Modules (each small and importable on its own; only ``noisy``, ``distributional``,
``network`` and ``rainbow`` need torch):

    config          RainbowConfig
    noisy           NoisyLinear (factorized Gaussian)
    segment_tree    SumSegmentTree, MinSegmentTree (vectorized batch ops)
    replay          PrioritizedReplayBuffer, linear_beta, beta_by_step
    nstep           NStepAccumulator, TransitionBatch
    distributional  make_support, project_distribution (C51)
    network         RainbowNetwork (MLP trunk, dueling noisy C51 heads)
    rainbow         RainbowAgent, resolve_device, checkpoint errors

The names are also re-exported here, imported lazily on first access.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "RainbowConfig": "config",
    "NoisyLinear": "noisy",
    "SumSegmentTree": "segment_tree",
    "MinSegmentTree": "segment_tree",
    "PrioritizedReplayBuffer": "replay",
    "linear_beta": "replay",
    "beta_by_step": "replay",
    "NStepAccumulator": "nstep",
    "TransitionBatch": "nstep",
    "make_support": "distributional",
    "project_distribution": "distributional",
    "RainbowNetwork": "network",
    "RainbowAgent": "rainbow",
    "resolve_device": "rainbow",
    "CheckpointError": "rainbow",
    "CheckpointMismatchError": "rainbow",
    "CheckpointCorruptError": "rainbow",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{mod}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
