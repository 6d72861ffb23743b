"""Render a rollout of a controller to an MP4 (imageio-ffmpeg, H.264) or a GIF.

    render_rollout("colorado_springs", "fcfs", "out.mp4", duration=60)

One frame of the initial state, then one per engine sub-step (``step_length``), so
``duration / step_length + 1`` frames; ``fps=None`` plays at true speed
(``1 / step_length`` frames per second of video per simulated second). The returned
dict has ``frames`` (written), ``fps_achieved`` (frames rendered and encoded per
wall-clock second), ``fps`` (of the video), ``path``, ``wall_s``, ``sim_time`` and the
engine's ``metrics`` summary at the end.

Controllers:

- ``"signalized"``: pre-timed signals (HV-Signalized; ``rv_rate`` defaults to 0);
- ``"unsignalized"``: right-of-way rules (HV-Unsignalized; ``rv_rate`` defaults to 0);
- ``"always_go"``, ``"fcfs"``: the engine's rule-based RV controllers (``rv`` mode,
  ``rv_rate`` defaults to 0.6), asked at every sub-step;
- a callable ``controller(engine) -> (vehicles, actions)`` answering the engine's
  decision requests (same contract as :mod:`narl_highway.engine.controllers`);
- an object with ``act_batch(obs, info) -> actions`` (a batched policy on the env's
  observation array: int [max_rvs], -1 on padding rows), e.g. a trained agent; its
  decisions are made every ``decision_interval`` (``env_config``).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

BASELINES = {"signalized": "signalized", "unsignalized": "unsignalized"}
RULE_CONTROLLERS = ("always_go", "fcfs")


def _controller_setup(controller):
    """(junction_mode, default rv_rate, engine-level controller or None, batched policy or None)."""
    if isinstance(controller, str):
        if controller in BASELINES:
            return BASELINES[controller], 0.0, None, None
        if controller in RULE_CONTROLLERS:
            from ..engine.controllers import make_controller

            return "rv", 0.6, make_controller(controller), None
        raise ValueError(f"unknown controller {controller!r}; known: {sorted(BASELINES) + list(RULE_CONTROLLERS)}, "
                         "a callable (engine) -> (vehicles, actions), or an object with act_batch(obs, info)")
    if hasattr(controller, "act_batch"):
        return "rv", 0.6, None, controller
    if callable(controller):
        return "rv", 0.6, controller, None
    raise TypeError(f"controller must be a name, a callable or a policy with act_batch, got {type(controller).__name__}")


def _writer(out_path: Path, fps: float):
    from ..extras import require

    iio = require("imageio.v2", "writing a video")

    suffix = out_path.suffix.lower()
    if suffix == ".mp4":
        return iio.get_writer(str(out_path), fps=fps, codec="libx264", quality=7, macro_block_size=16,
                              ffmpeg_log_level="error", pixelformat="yuv420p")
    if suffix == ".gif":
        return iio.get_writer(str(out_path), mode="I", duration=1000.0 / fps, loop=0)
    raise ValueError(f"out_path must end in .mp4 or .gif, got {out_path.name!r}")


def render_rollout(scenario, controller="fcfs", out_path="rollout.mp4", duration: float = 60.0, fps: float | None = None,
                   zoom_intersection=None, progress: bool = True, *, seed: int = 0, rv_rate: float | None = None,
                   step_length: float = 1.0, size: tuple[int, int] = (720, 720), env_config: dict | None = None) -> dict:
    """Simulate ``duration`` s of ``scenario`` under ``controller`` and write every sub-step as a frame.

    ``scenario``: a name (``colorado_springs``, ``grid-3x3``), folder or Scenario object.
    ``zoom_intersection``: None for the whole network, else a controlled-intersection
    index or junction id to zoom on. ``env_config``: further NarlEnv config overrides.
    """
    from ..envs.base import NO_ACTION, NarlEnv
    from ..envs.config import merge_config

    out_path = Path(out_path)
    if out_path.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"out_path must end in .mp4 or .gif, got {out_path.name!r}")
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    mode, default_rate, engine_ctrl, policy = _controller_setup(controller)
    fps = float(fps) if fps is not None else 1.0 / float(step_length)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be > 0, got {fps!r}")
    w, h = (int(size[0]), int(size[1]))
    base = {
        "scenario": scenario, "junction_mode": mode, "rv_rate": default_rate if rv_rate is None else float(rv_rate),
        "duration": float(duration), "warmup": 0.0, "step_length": float(step_length),
        "decision_interval": float(step_length), "seed": int(seed), "skip_idle": False,
        "render": {"view": "network" if zoom_intersection is None else "intersection",
                   "intersection": zoom_intersection, "width": w, "height": h, "substep_frames": True},
    }
    config = merge_config(merge_config(NarlEnv.default_config(), base), env_config)
    env = NarlEnv(config, render_mode="rgb_array")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=float(duration), unit="sim s", desc=f"render {out_path.name}", leave=True)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    writer = _writer(out_path, fps)
    frames = 0
    t0 = time.perf_counter()
    try:
        obs, info = env.reset(seed=int(seed))
        batch = env.render_frames or [env.render()]
        for f in batch:
            writer.append_data(f)
        frames += len(batch)
        last_t = info["time"]
        if bar is not None:
            bar.update(last_t)
        while True:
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
            for f in env.render_frames:
                writer.append_data(f)
            frames += len(env.render_frames)
            if bar is not None:
                bar.update(info["time"] - last_t)
            last_t = info["time"]
            if terminated or truncated:
                break
    finally:
        writer.close()
        if bar is not None:
            bar.close()
        env.close()
    wall = time.perf_counter() - t0
    return {"frames": frames, "fps_achieved": frames / wall if wall > 0 else float("inf"), "fps": fps,
            "path": str(out_path), "wall_s": wall, "sim_time": float(info["time"]),
            "metrics": info.get("metrics", env.engine.metrics.summary())}
