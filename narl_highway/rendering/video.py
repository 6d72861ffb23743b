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

Controllers: anything :func:`narl_highway.controllers.run_episode` takes (a built-in name
``hv_signalized``, ``hv_unsignalized``, ``always_go``, ``fcfs``; ``module:attr``;
``path/to/file.py:Name``; ``checkpoint.pt``; a :class:`~narl_highway.controllers.Resolved`;
a callable ``controller(engine) -> (vehicles, actions)``). The rollout is that one run
path, drawn step by step, so a video's run is the run ``narl simulate`` makes with the
same seed (its metrics are returned).
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

from ..fileio import ordinary_mode

DEFAULT_FPS = 10.0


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
                   step_length: float = 1.0, size: tuple[int, int] = (720, 720), speed: float = 1.0,
                   start: float = 0.0, zoom_radius: float | None = None, control_zone_length: float = 30.0,
                   overlay: bool = True, vehicle_graphics: str = "auto") -> dict:
    """Simulate ``start + duration`` s of ``scenario`` under ``controller``; write ``duration`` s of it as a video.

    ``scenario``: a name (``colorado_springs``, ``grid-3x3``), folder or Scenario object.
    ``zoom_intersection``: None for the whole network, else a controlled-intersection
    index or junction id to zoom on (``zoom_radius`` m around it, default 60).
    ``vehicle_graphics``: 'highway_env', 'simple' (dots) or 'auto' (by zoom). See the
    module doc for ``fps``, ``speed`` and ``start``.
    """
    from ..controllers import resolve_controller, run_episode
    from .interpolation import Snapshot
    from .renderer import NetworkRenderer

    out_path = check_output(out_path)
    duration = _positive("duration", duration)
    speed = _positive("speed", speed)
    fps = _positive("fps", fps if fps is not None else DEFAULT_FPS)
    dt = _positive("step_length", step_length)
    radius = 60.0 if zoom_radius is None else _positive("zoom_radius", zoom_radius)
    if isinstance(start, bool) or not isinstance(start, (int, float)) or not math.isfinite(start) or start < 0:
        raise ValueError(f"start must be a finite number >= 0, got {start!r}")
    if out_path.suffix.lower() == ".gif":
        _check_gif_fps(fps)
    n_frames = int(round(duration * fps / speed))
    if n_frames < 1:
        raise ValueError(f"duration {duration:g} s at speed {speed:g} and {fps:g} fps makes no frame")
    if isinstance(controller, str):
        controller = resolve_controller(controller)
    # whole steps covering every frame's time (drawn in between by interpolation)
    total = math.ceil((float(start) + duration) / dt - 1e-9) * dt
    w, h = (int(size[0]), int(size[1]))
    note = "real time" if speed == 1 else f"{speed:g}x real time"
    state = {"renderer": None, "before": None, "frames": 0, "step": 0}
    bar = tmp = writer = None

    def on_start(engine):
        state["renderer"] = NetworkRenderer(engine.graph, engine.inter, width=w, height=h,
                                            view="network" if zoom_intersection is None else "intersection",
                                            intersection=zoom_intersection, zoom_radius=radius, overlay=overlay,
                                            vehicle_graphics=vehicle_graphics, zone_length=float(control_zone_length))
        state["before"] = Snapshot.of(engine)

    def on_step(engine):
        before, after = state["before"], Snapshot.of(engine)
        tracks = state["renderer"].interpolator.step(before, after)
        step = state["step"]
        # the frames whose time falls in this step: [step, step + 1) steps from t = 0
        while state["frames"] < n_frames:
            u = (float(start) + state["frames"] * speed / fps) / dt
            if u >= step + 1 - 1e-9:
                break
            writer.append_data(state["renderer"].draw(tracks.frame(min(max(u - step, 0.0), 1.0 - 1e-12)), note=note))
            state["frames"] += 1
        if bar is not None:
            bar.update(after.time - before.time)
        state["before"] = after
        state["step"] = step + 1

    try:
        fd, tmp_name = tempfile.mkstemp(prefix="." + out_path.stem + ".", suffix=".partial" + out_path.suffix,
                                        dir=out_path.parent)
        os.close(fd)
        tmp = Path(tmp_name)
        os.chmod(tmp, ordinary_mode())  # mkstemp makes it private; the video gets the usual permissions
        writer = _writer(tmp, fps)
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, unit="sim s", desc=f"render {out_path.name}", leave=True)  # the undrawn start too
        t0 = time.perf_counter()
        ep = run_episode(scenario, controller, seed=int(seed), duration=total, measure_start=0.0, rv_rate=rv_rate,
                         step_length=dt, control_zone_length=float(control_zone_length), on_start=on_start,
                         progress=on_step)
        frames = state["frames"]
        if frames != n_frames:
            raise RuntimeError(f"the run ended at t = {state['before'].time:g} s after frame {frames} of {n_frames}")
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
    return {"frames": frames, "fps_achieved": frames / wall if wall > 0 else float("inf"), "fps": fps, "speed": speed,
            "video_s": frames / fps, "path": str(out_path), "wall_s": wall, "sim_time": float(state["before"].time),
            "metrics": ep.metrics, "junction_mode": ep.mode, "rv_rate": ep.rv_rate}
