"""Gymnasium registration of the narl_highway environments.

``register_envs()`` registers (idempotently: ids already in the registry are left alone)

- ``narl-colorado-v0`` -> :class:`narl_highway.envs.colorado.ColoradoEnv`
- ``narl-grid-v0`` -> :class:`narl_highway.envs.grid.GridEnv`
- ``narl-single-v0`` -> :class:`narl_highway.envs.single.SingleIntersectionEnv`

with string entry points, so nothing heavy is imported until ``gymnasium.make`` and a
process started with ``spawn`` resolves them by importing the module. Configure with
``gymnasium.make(id, config={...}, render_mode="rgb_array")``. Each id also has a vector
entry point (:data:`VECTOR_ENTRY_POINTS`): ``gymnasium.make_vec(id, num_envs=B,
vectorization_mode="vector_entry_point", config={...})`` returns the batched
:class:`narl_highway.envs.vector.NarlVectorEnv`.
"""
from __future__ import annotations

ENV_ENTRY_POINTS = {
    "narl-colorado-v0": "narl_highway.envs.colorado:ColoradoEnv",
    "narl-grid-v0": "narl_highway.envs.grid:GridEnv",
    "narl-single-v0": "narl_highway.envs.single:SingleIntersectionEnv",
}

VECTOR_ENTRY_POINTS = {
    "narl-colorado-v0": "narl_highway.envs.vector:colorado_vec",
    "narl-grid-v0": "narl_highway.envs.vector:grid_vec",
    "narl-single-v0": "narl_highway.envs.vector:single_vec",
}


def register_envs() -> list[str]:
    """Register every narl env id not yet registered; returns the ids (all of them)."""
    import gymnasium as gym

    for env_id, entry_point in ENV_ENTRY_POINTS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, vector_entry_point=VECTOR_ENTRY_POINTS[env_id])
    return list(ENV_ENTRY_POINTS)
