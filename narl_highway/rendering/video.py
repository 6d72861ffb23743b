"""Render a rollout of a controller to an MP4 (imageio-ffmpeg, H.264) or a GIF.

    render_rollout("colorado_springs", "fcfs", "out.mp4", duration=60, speed=2)

True speed: the video plays ``speed`` simulated seconds per second (1 = real time), so it
lasts ``duration / speed`` s, at ``fps`` frames per second (default 10). Frame ``j`` shows
the state at simulated time ``start + j * speed / fps``, so there are
``round(duration * fps / speed)`` frames. The engine still advances in whole steps
(``step_length``); frames between two steps show vehicle poses interpolated along their
lanes (:mod:`.interpolation`), which reads the engine and never writes it: the run, its
metrics and its random draws are the same as without rendering. ``start`` s are simulated
before the first frame (not drawn), so a video can begin with traffic on the roads.

The returned dict has ``frames`` (written), ``fps_achieved`` (frames rendered and encoded
per wall-clock second), ``fps`` (of the video), ``speed``, ``video_s`` (its length),
``path``, ``wall_s``, ``sim_time`` and the engine's ``metrics`` summary at the end.

The video is written to a temporary file beside ``out_path`` and renamed into place when
complete; ``out_path`` is checked for writability before anything is simulated, so a
failed render never leaves a half-written file nor loses the work of a long one.

Controllers:

- ``"signalized"``: pre-timed signals (HV-Signalized; ``rv_rate`` defaults to 0);
- ``"unsignalized"``: right-of-way rules (HV-Unsignalized; ``rv_rate`` defaults to 0);
- ``"always_go"``, ``"fcfs"``: the engine's rule-based RV controllers (``rv`` mode,
  ``rv_rate`` defaults to 0.6), asked at every sub-step;
- any other controller spec (``module:attr``, ``path/to/file.py:Name``, ``checkpoint.pt``)
  or a :class:`narl_highway.controllers.Resolved` (:mod:`narl_highway.controllers`);
- a callable ``controller(engine) -> (vehicles, actions)`` answering the engine's
  decision requests (same contract as :mod:`narl_highway.engine.controllers`);
- an object with ``act_batch(obs, info) -> actions`` (a batched policy on the env's
  observation array: int [max_rvs], -1 on padding rows), e.g. a trained agent
  (:class:`narl_highway.agents.evaluate.PolicyController`); if it has
  ``check_env(env)``, that is called first (the check ``narl evaluate`` makes: the
  checkpoint's scenario and observation layout must be this env's).
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ..fileio import ordinary_mode

DEFAULT_FPS = 10.0


def _controller_setup(controller):
    """(junction_mode, default rv_rate, engine-level controller or None, batched policy or None)."""
    from ..controllers import ControllerError, Resolved, resolve_controller

    if isinstance(controller, str):
        controller = resolve_controller(controller)
    if isinstance(controller, Resolved):
        return controller.mode, controller.default_rv_rate, controller.fresh(), controller.policy
    if hasattr(controller, "act_batch"):
        return "rv", 0.6, None, controller
    if callable(controller):
        return "rv", 0.6, controller, None
    raise ControllerError(f"controller must be a spec, a callable or a policy with act_batch, got "
                          f"{type(controller).__name__}")


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def check_output(out_path) -> Path:
    """``out_path`` as a Path, after checking that a video can be written there (raises ValueError)."""
    out_path = Path(out_path)
    if out_path.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"out_path must end in .mp4 or .gif, got {out_path.name!r}")
    if out_path.is_dir():
        raise ValueError(f"cannot write the video to {out_path}: it is a directory")
    if out_path.exists() and not os.access(out_path, os.W_OK):
        raise ValueError(f"cannot write the video to {out_path}: the file exists and is not writable")
    try:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix="." + out_path.name + ".", suffix=".probe", dir=out_path.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"cannot write the video to {out_path}: {exc.strerror or exc}") from None
    return out_path


def _writer(path: Path, fps: float):
    from ..extras import require

    iio = require("imageio.v2", "writing a video")

    if path.suffix.lower() == ".mp4":
        return iio.get_writer(str(path), fps=fps, codec="libx264", quality=7, macro_block_size=16,
                              ffmpeg_log_level="error", pixelformat="yuv420p")
    return iio.get_writer(str(path), mode="I", duration=1000.0 / fps, loop=0)


def _check_gif_fps(fps: float) -> None:
    # GIF frame delays are whole centiseconds: any other fps would play at a false speed
    delay_cs = 100.0 / fps
    if abs(delay_cs - round(delay_cs)) > 1e-9 or round(delay_cs) < 2:
        raise ValueError(f"a GIF stores frame delays in whole hundredths of a second (and viewers slow down delays "
                         f"under 0.02 s): use an fps that divides 100 and is at most 50 (10, 20, 25, 50), got {fps:g}; "
                         "or write an .mp4")


def render_rollout(scenario, controller="fcfs", out_path="rollout.mp4", duration: float = 60.0, fps: float | None = None,
                   zoom_intersection=None, progress: bool = True, *, seed: int = 0, rv_rate: float | None = None,
                   step_length: float = 1.0, size: tuple[int, int] = (720, 720), env_config: dict | None = None,
                   speed: float = 1.0, start: float = 0.0, zoom_radius: float | None = None) -> dict:
    """Simulate ``start + duration`` s of ``scenario`` under ``controller``; write ``duration`` s of it as a video.

    ``scenario``: a name (``colorado_springs``, ``grid-3x3``), folder or Scenario object.
    ``zoom_intersection``: None for the whole network, else a controlled-intersection
    index or junction id to zoom on (``zoom_radius`` m around it). ``env_config``: further
    NarlEnv config overrides. See the module doc for ``fps``, ``speed`` and ``start``.
    """
    from ..envs.base import NO_ACTION, NarlEnv
    from ..envs.config import merge_config
    from .interpolation import Snapshot
    from .renderer import NetworkRenderer

    out_path = check_output(out_path)
    duration = _positive("duration", duration)
    speed = _positive("speed", speed)
    fps = _positive("fps", fps if fps is not None else DEFAULT_FPS)
    dt = _positive("step_length", step_length)
    if isinstance(start, bool) or not isinstance(start, (int, float)) or not math.isfinite(start) or start < 0:
        raise ValueError(f"start must be a finite number >= 0, got {start!r}")
    if out_path.suffix.lower() == ".gif":
        _check_gif_fps(fps)
    n_frames = int(round(duration * fps / speed))
    if n_frames < 1:
        raise ValueError(f"duration {duration:g} s at speed {speed:g} and {fps:g} fps makes no frame")
    mode, default_rate, engine_ctrl, policy = _controller_setup(controller)
    w, h = (int(size[0]), int(size[1]))
    # whole steps covering every frame's time; each env step is one engine step (drawn in between)
    total = math.ceil((float(start) + duration) / dt - 1e-9) * dt
    base = {
        "scenario": scenario, "junction_mode": mode, "rv_rate": default_rate if rv_rate is None else float(rv_rate),
        "duration": total, "warmup": 0.0, "step_length": dt, "decision_interval": dt, "seed": int(seed),
        "skip_idle": False,
    }
    config = merge_config(merge_config(NarlEnv.default_config(), base), env_config)
    for key in ("step_length", "decision_interval", "skip_idle", "duration"):
        if config[key] != base[key]:
            raise ValueError(f"render_rollout sets env config {key!r} itself ({base[key]!r}; every engine step is "
                             f"drawn), got {config[key]!r} in env_config")
    env = NarlEnv(config)
    bar = None
    tmp = None
    writer = None
    frames = 0
    try:
        if policy is not None and hasattr(policy, "check_env"):
            policy.check_env(env)  # another scenario or observation layout: a clear error before any work
        r = config["render"]
        renderer = NetworkRenderer(env.graph, env.inter, width=w, height=h,
                                   view="network" if zoom_intersection is None else "intersection",
                                   intersection=zoom_intersection,
                                   zoom_radius=r["zoom_radius"] if zoom_radius is None else _positive("zoom_radius", zoom_radius),
                                   overlay=r["overlay"], vehicle_graphics=r["vehicle_graphics"],
                                   zone_length=float(config["control_zone_length"]))
        fd, tmp_name = tempfile.mkstemp(prefix="." + out_path.stem + ".", suffix=".partial" + out_path.suffix,
                                        dir=out_path.parent)
        os.close(fd)
        tmp = Path(tmp_name)
        os.chmod(tmp, ordinary_mode())  # mkstemp makes it private; the video gets the usual permissions
        writer = _writer(tmp, fps)
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, unit="sim s", desc=f"render {out_path.name}", leave=True)  # the undrawn start too
        note = "real time" if speed == 1 else f"{speed:g}x real time"
        t0 = time.perf_counter()
        obs, info = env.reset(seed=int(seed))
        before = Snapshot.of(env.engine)
        step = 0  # engine steps done
        interp = renderer.interpolator
        done = False
        while not done:  # to the end of the run, so that its metrics cover all of it
            actions = np.full(env.max_rvs, NO_ACTION, np.int64)
            mask = info["action_mask"]
            if policy is not None:
                actions = np.asarray(policy.act_batch(obs, info), np.int64).reshape(-1)
                actions = np.where(mask, actions, NO_ACTION)
            elif engine_ctrl is not None and mask.any():
                veh, act = engine_ctrl(env.engine)
                slot = {int(v): j for j, v in enumerate(info["rv_ids"][mask].tolist())}
                for v, a in zip(np.asarray(veh).tolist(), np.asarray(act).tolist()):
                    j = slot.get(int(v))
                    if j is not None:
                        actions[j] = int(a)
                # awaiting RVs the controller left unanswered keep Stop (conservative)
                actions = np.where(mask & (actions == NO_ACTION), 0, actions)
            obs, _, terminated, truncated, info = env.step(actions)
            done = terminated or truncated
            after = Snapshot.of(env.engine)
            tracks = interp.step(before, after)
            # the frames whose time falls in this step: [step, step + 1) steps from t = 0
            while frames < n_frames:
                u = (float(start) + frames * speed / fps) / dt
                if u >= step + 1 - 1e-9:
                    break
                writer.append_data(renderer.draw(tracks.frame(min(max(u - step, 0.0), 1.0 - 1e-12)), note=note))
                frames += 1
            if bar is not None:
                bar.update(after.time - before.time)
            before = after
            step += 1
        if frames != n_frames:
            raise RuntimeError(f"the run ended at t = {before.time:g} s after frame {frames} of {n_frames}")
        wall = time.perf_counter() - t0
        writer.close()
        writer = None
        os.replace(tmp, out_path)
        tmp = None
    finally:
        if writer is not None:
            writer.close()
        if tmp is not None and tmp.exists():
            tmp.unlink()
        if bar is not None:
            bar.close()
        env.close()
    return {"frames": frames, "fps_achieved": frames / wall if wall > 0 else float("inf"), "fps": fps, "speed": speed,
            "video_s": frames / fps, "path": str(out_path), "wall_s": wall, "sim_time": float(env.engine.time),
            "metrics": env.engine.metrics.summary()}
