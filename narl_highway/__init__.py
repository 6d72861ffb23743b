"""narl_highway: a fast, inspectable simulator for mixed human/robot traffic on city
networks, NARL Rainbow DQN agents, and a libsumo validation backend.

Importing the package registers the gymnasium ids ``narl-colorado-v0``, ``narl-grid-v0``
and ``narl-single-v0`` (idempotently; string entry points, so nothing heavy loads).
"""
from .envs.registration import register_envs as _register_envs

__version__ = "0.1.0"

_register_envs()
