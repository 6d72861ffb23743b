"""Optional dependencies: the extras of the distribution, and one clear error when one is missing.

The core (engine, environments, agents, ``narl simulate``, ``evaluate``, ``scenario``)
imports none of these at import time. Extras (``pip install "narl_highway[NAME]"``):

- ``sumo``: libsumo, eclipse-sumo (the ``sumo``/``netgenerate`` binaries) and sumolib:
  the SUMO backend, ``narl validate``, ``narl bench`` and building ``grid-RxC`` scenarios;
- ``train``: tensorboard (``narl train`` writes its scalars there);
- ``render``: highway-env (its pygame drawing) and imageio-ffmpeg (``narl render``);
- ``pettingzoo``: the PettingZoo adapter (:class:`narl_highway.envs.NarlParallelEnv`);
- ``ray``: Ray core (``narl validate --executor ray``);
- ``rllib``: ``ray[rllib]``, the RLlib adapter (:mod:`narl_highway.envs.rllib`) and
  ``examples/rllib_train.py``; it pins gymnasium 1.2.2 and brings pyarrow, which is why
  it is an extra and not the core (the core works on gymnasium 1.2 and 1.4);
- ``sb3``: Stable-Baselines3 (``examples/sb3_ppo.py``);
- ``dev``: all of them and pytest (what the tests need, and what CI installs).
"""
from __future__ import annotations

import importlib

__all__ = ["EXTRAS", "MissingExtraError", "require", "check_extra"]

#: extra -> the modules it provides (top-level import names)
EXTRAS = {
    "sumo": ("libsumo", "sumolib", "sumo"),
    "train": ("tensorboard",),
    "render": ("highway_env", "pygame", "imageio", "imageio_ffmpeg"),
    "pettingzoo": ("pettingzoo",),
    "ray": ("ray",),
    # ray.rllib ships inside ray: with Ray core alone, its own dependencies are what is missing
    "rllib": ("ray.rllib", "tree", "pyarrow"),
    "sb3": ("stable_baselines3",),
}
_EXTRA_OF = {m: extra for extra, mods in EXTRAS.items() for m in mods}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""


def require(module: str, needed_for: str):
    """``importlib.import_module(module)``; when its (optional) package is not installed,
    :class:`MissingExtraError` saying that ``needed_for`` needs it and which extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        missing = (exc.name or "").split(".")[0]
        if missing != module.split(".")[0] and missing not in _EXTRA_OF:
            raise  # installed, but broken inside: its own error says more
        # the extra of the longest package above the module asked for ('ray.rllib' -> rllib,
        # though 'ray' is the missing one), else the missing dependency's
        parts = module.split(".") if missing == module.split(".")[0] else [missing]
        extra = next((_EXTRA_OF[".".join(parts[:i])] for i in range(len(parts), 0, -1)
                      if ".".join(parts[:i]) in _EXTRA_OF), None)
        how = f'pip install "narl_highway[{extra}]"' if extra else f"pip install {missing}"
        raise MissingExtraError(f"{needed_for} needs {missing}, which is not installed: {how}") from exc


def check_extra(extra: str, needed_for: str) -> None:
    """Import every module of ``extra`` (:data:`EXTRAS`), or raise :class:`MissingExtraError`."""
    for module in EXTRAS[extra]:
        require(module, needed_for)
