"""Gymnasium environments (batched multi-agent) and adapters.

- :class:`NarlEnv` (:mod:`.base`): the shared environment; families
  :class:`ColoradoEnv`, :class:`GridEnv`, :class:`SingleIntersectionEnv`;
- :class:`SingleAgentEnv` (:mod:`.wrappers`): a single-agent view (joint Stop/Go vector,
  padding ignored; the raw envs pass gymnasium's ``check_env`` too);
- :class:`NarlParallelEnv` (:mod:`.parallel`): a PettingZoo ``ParallelEnv`` adapter.

Importing this package registers the gymnasium ids (:func:`register_envs`).
"""
from __future__ import annotations

from .base import NO_ACTION, NarlEnv, Transitions
from .colorado import ColoradoEnv
from .config import ConfigError
from .grid import GridEnv
from .registration import ENV_ENTRY_POINTS, register_envs
from .single import SingleIntersectionEnv

register_envs()


def __getattr__(name: str):
    # the adapters import pettingzoo lazily
    if name == "NarlParallelEnv":
        from .parallel import NarlParallelEnv

        return NarlParallelEnv
    if name == "SingleAgentEnv":
        from .wrappers import SingleAgentEnv

        return SingleAgentEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["NO_ACTION", "NarlEnv", "Transitions", "ColoradoEnv", "GridEnv", "SingleIntersectionEnv", "ConfigError",
           "ENV_ENTRY_POINTS", "register_envs", "NarlParallelEnv", "SingleAgentEnv"]
