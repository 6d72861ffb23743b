"""Finding SUMO and building its command line.

:func:`check_sumo` says which SUMO is used (libsumo by default, or the ``sumo`` binary
for TraCI) and returns its version, with a clear error when it is missing or broken.
:func:`sumo_command` builds the argument list that both ``libsumo.start`` and
``traci.start`` take; every option the validation runs depend on is written explicitly.

Choices (each one a parameter):

- ``--time-to-teleport -1`` by default: SUMO never teleports a jammed vehicle. The
  lightweight engine never removes or moves a vehicle either, so with teleporting on,
  SUMO would resolve gridlocks that the other backend keeps, and arrivals and waiting
  times would not be comparable. Teleports are counted and reported either way; pass
  ``time_to_teleport=300`` for SUMO's own default.
- ``--collision.action warn`` and ``--collision.check-junctions true``: collisions are
  detected on lanes and inside junctions, counted, and the vehicles carry on (no
  teleport, no removal), so collisions do not change the demand that is served.
- ``--collision.mingap-factor 0`` by default: only physical overlaps count as
  collisions. SUMO's default registers a "collision" whenever a follower's gap drops
  below its ``minGap`` (2.5 m), which is a car-following diagnostic, not the hard
  collision (vehicles overlapping) that the design reports as the safety figure.
- ``--max-depart-delay -1``: a vehicle that cannot be inserted waits in the insertion
  queue for ever (it is reported as still queued), it is never dropped.
- ``--time-to-impatience``: SUMO's default (300 s) is written explicitly; pass ``-1``
  to disable impatience growth at junctions.
- Vehicle types are explicit in the route file (``carFollowModel="IDM"``, ``sigma=0``),
  so no ``--default.carfollowmodel`` is passed. Gzipped nets (``.net.xml.gz``) are read
  by SUMO directly.
"""
from __future__ import annotations

import math
import operator
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Sequence

__all__ = ["SumoUnavailableError", "SumoSimulationError", "find_sumo_binary", "check_sumo", "sumo_command"]


class SumoUnavailableError(RuntimeError):
    """SUMO (libsumo, traci or the ``sumo`` binary) is missing or does not work."""


class SumoSimulationError(RuntimeError):
    """SUMO refused to start or failed while stepping; ``sumo_errors`` is its error log."""

    def __init__(self, message: str, sumo_errors: str = "") -> None:
        self.sumo_errors = sumo_errors
        text = message
        if sumo_errors.strip():
            text += "\n--- SUMO error log ---\n" + sumo_errors.strip()
        super().__init__(text)


def find_sumo_binary(name: str = "sumo") -> str:
    """Path of a SUMO executable: ``$SUMO_HOME/bin``, then the ``eclipse-sumo`` wheel, then PATH."""
    exe = name + (".exe" if os.name == "nt" else "")
    candidates: list[Path] = []
    home = os.environ.get("SUMO_HOME")
    if home:
        candidates.append(Path(home) / "bin" / exe)
    try:
        import sumo as _sumo_pkg  # the eclipse-sumo wheel

        pkg_home = getattr(_sumo_pkg, "SUMO_HOME", None)
        if pkg_home:
            candidates.append(Path(pkg_home) / "bin" / exe)
    except ImportError:
        pass
    for cand in candidates:
        if cand.is_file() and os.access(cand, os.X_OK):
            return str(cand)
    found = shutil.which(name)
    if found:
        return found
    looked = ", ".join(str(c) for c in candidates) or "no SUMO_HOME, no eclipse-sumo package"
    raise SumoUnavailableError(
        f"SUMO executable {name!r} not found (looked in: {looked}; and on PATH). "
        "Install it with `pip install eclipse-sumo` or set SUMO_HOME."
    )


_VERSION_RE = re.compile(r"(\d+\.\d+\.\d+\S*)")


def check_sumo(use_traci: bool = False, binary: str | None = None) -> str:
    """Check that SUMO can be used and return its version (e.g. ``"1.28.0"``).

    With ``use_traci=False`` (default) libsumo must import and report a version. With
    ``use_traci=True`` the ``traci`` package must import and the ``sumo`` binary (found
    by :func:`find_sumo_binary`, or ``binary``) must run ``--version``. Raises
    :class:`SumoUnavailableError` with the reason otherwise.
    """
    if not use_traci:
        try:
            import libsumo
        except ImportError as exc:
            raise SumoUnavailableError(
                f"libsumo cannot be imported ({exc}); install it with `pip install \"narl_highway[sumo]\"` "
                "(or use use_traci=True with a sumo binary)"
            ) from exc
        try:
            _, text = libsumo.getVersion()
        except Exception as exc:  # noqa: BLE001
            raise SumoUnavailableError(f"libsumo is installed but broken: getVersion() failed: {exc}") from exc
        m = _VERSION_RE.search(text)
        if not m:
            raise SumoUnavailableError(f"libsumo reported an unreadable version {text!r}")
        return m.group(1)
    try:
        import traci  # noqa: F401
    except ImportError as exc:
        raise SumoUnavailableError(f"traci cannot be imported ({exc}); install it with "
                                   "`pip install \"narl_highway[sumo]\"`") from exc
    exe = binary or find_sumo_binary("sumo")
    try:
        proc = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SumoUnavailableError(f"SUMO binary {exe} does not run: {exc}") from exc
    first = (proc.stdout or proc.stderr).strip().splitlines()[:1]
    m = _VERSION_RE.search(first[0]) if first else None
    if proc.returncode != 0 or not m:
        raise SumoUnavailableError(
            f"SUMO binary {exe} is broken: `--version` exited with {proc.returncode}: "
            f"{(proc.stderr or proc.stdout).strip()[:500]!r}"
        )
    return m.group(1)


def _positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return v


def sumo_command(
    net_path: str | os.PathLike, route_path: str | os.PathLike | None, step_length: float = 1.0, seed: int = 0,
    extra: Sequence[str] = (), *, binary: str | None = None, time_to_teleport: float = -1,
    collision_mingap_factor: float = 0.0, time_to_impatience: float = 300.0, no_warnings: bool = True,
    error_log: str | os.PathLike | None = None,
) -> list[str]:
    """The SUMO argument list (``argv[0]`` is the binary) for ``libsumo.start`` / ``traci.start``.

    ``net_path`` (``.net.xml`` or ``.net.xml.gz``) and ``route_path`` must exist
    (``FileNotFoundError`` naming the file otherwise); ``route_path=None`` starts without
    routes. ``binary`` defaults to the found ``sumo`` executable, or the bare name
    ``"sumo"`` if none is installed (libsumo ignores ``argv[0]``). ``extra`` is appended
    last, so it overrides anything above. See the module docstring for the choices.
    """
    net = Path(net_path)
    if not net.is_file():
        raise FileNotFoundError(f"SUMO net file not found: {net}")
    step = _positive("step_length", step_length)
    try:
        if isinstance(seed, bool):
            raise TypeError
        seed = operator.index(seed)
    except TypeError:
        raise ValueError(f"seed must be an integer, got {seed!r}") from None
    if not (0 <= seed < 2**31):
        raise ValueError(f"seed must be in [0, 2**31), got {seed!r}")
    tt = float(time_to_teleport)
    if not math.isfinite(tt):
        raise ValueError(f"time_to_teleport must be finite (<= 0 disables teleporting), got {time_to_teleport!r}")
    mg = float(collision_mingap_factor)
    if not math.isfinite(mg) or mg < 0:
        raise ValueError(f"collision_mingap_factor must be >= 0, got {collision_mingap_factor!r}")
    ti = float(time_to_impatience)
    if not math.isfinite(ti):
        raise ValueError(f"time_to_impatience must be finite (<= 0 disables impatience), got {time_to_impatience!r}")
    if isinstance(extra, (str, bytes)):
        raise TypeError("extra must be a sequence of argument strings, not one string")
    extra = [str(a) for a in extra]
    if binary is None:
        try:
            binary = find_sumo_binary("sumo")
        except SumoUnavailableError:
            binary = "sumo"
    cmd = [str(binary), "--net-file", str(net)]
    if route_path is not None:
        routes = Path(route_path)
        if not routes.is_file():
            raise FileNotFoundError(f"SUMO route file not found: {routes}")
        cmd += ["--route-files", str(routes)]
    cmd += [
        "--begin", "0",
        "--step-length", f"{step:g}",
        "--seed", str(seed),
        "--no-step-log", "true",
        "--duration-log.disable", "true",
        "--time-to-teleport", f"{tt:g}",
        "--max-depart-delay", "-1",
        "--time-to-impatience", f"{ti:g}",
        "--collision.action", "warn",
        "--collision.check-junctions", "true",
        "--collision.mingap-factor", f"{mg:g}",
    ]
    if no_warnings:
        cmd += ["--no-warnings", "true"]
    if error_log is not None:
        cmd += ["--error-log", str(error_log)]
    return cmd + extra
