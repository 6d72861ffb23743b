"""Optional dependencies: the extras of the distribution, and one clear error when one is missing.

The core (engine, environments, agents, ``narl simulate``, ``evaluate``, ``scenario``)
imports none of these at import time. Extras (``pip install "narl_highway[NAME]"``):

- ``sumo``: libsumo, eclipse-sumo (the ``sumo``/``netgenerate`` binaries) and sumolib:
  the SUMO backend, ``narl validate``, ``narl bench`` and building ``grid-RxC`` scenarios;
- ``train``: tensorboard (``narl train`` writes its scalars there);
- ``render``: highway-env (its pygame drawing) and imageio-ffmpeg (``narl render``);
- ``pettingzoo``: the PettingZoo adapter (:class:`narl_highway.envs.NarlParallelEnv`);
- ``ray``: Ray (``narl validate --executor ray``);
- ``dev``: all of them and pytest (what the tests need).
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
        extra = _EXTRA_OF.get(missing)
        how = f'pip install "narl_highway[{extra}]"' if extra else f"pip install {missing}"
        raise MissingExtraError(f"{needed_for} needs {missing}, which is not installed: {how}") from exc


def check_extra(extra: str, needed_for: str) -> None:
    """Import every module of ``extra`` (:data:`EXTRAS`), or raise :class:`MissingExtraError`."""
    for module in EXTRAS[extra]:
        require(module, needed_for)
