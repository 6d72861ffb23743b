"""Rendering a person can watch: frames between engine steps at true speed, readable network
views and maps, and `narl render`'s errors (bad checkpoints, unwritable outputs)."""
from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import nets
from narl_highway.cli import app
from narl_highway.engine.controllers import make_controller
from narl_highway.rendering.geometry import LaneGeometry
from narl_highway.rendering.interpolation import Interpolator, Snapshot
from narl_highway.rendering.labels import overlaps, place_labels
from narl_highway.rendering.video import render_rollout
from narl_highway.simulation import make_engine

runner = CliRunner()


@pytest.fixture(scope="module")
def cross(tmp_path_factory):
    return nets.cross_scenario(tmp_path_factory.mktemp("cross"), rate=0.3)


@pytest.fixture(scope="module")
def colorado():
    from narl_highway.scenario import load_scenario

    return load_scenario("colorado_springs")


def _video_frames(path: Path) -> list[np.ndarray]:
    import imageio.v2 as iio

    if path.suffix == ".gif":
        return iio.mimread(path)
    return [f for f in iio.get_reader(str(path), format="FFMPEG")]  # len() of this reader is inf


def _gif_ms(path: Path) -> int:
    from PIL import Image

    total = 0
    with Image.open(path) as im:
        for frame in range(im.n_frames):  # Pillow merges equal consecutive frames, adding their delays
            im.seek(frame)
            total += im.info["duration"]
    return total


# ---------------------------------------------------------------------------------------- true speed
@pytest.mark.parametrize("suffix, duration, fps, speed", [(".mp4", 12.0, 10.0, 1.0), (".mp4", 12.0, 10.0, 2.0),
                                                          (".gif", 6.0, 20.0, 1.0), (".gif", 6.0, 10.0, 0.5)])
def test_frame_count_is_duration_times_fps_over_speed(cross, tmp_path, suffix, duration, fps, speed):
    out = tmp_path / f"v{suffix}"
    r = render_rollout(cross, "fcfs", out, duration=duration, fps=fps, speed=speed, progress=False, size=(96, 96))
    n = round(duration * fps / speed)
    assert r["frames"] == n and r["video_s"] == pytest.approx(duration / speed)
    if suffix == ".gif":  # what a viewer plays (Pillow merges equal consecutive frames): duration / speed
        assert _gif_ms(out) == pytest.approx(1000 * duration / speed)
    else:
        import imageio.v2 as iio

        assert len(_video_frames(out)) == n
        assert iio.get_reader(str(out), format="FFMPEG").get_meta_data()["fps"] == pytest.approx(fps)


def test_frames_between_steps_differ_and_start_skips_undrawn_time(cross, tmp_path):
    out = tmp_path / "v.mp4"
    r = render_rollout(cross, "hv_signalized", out, duration=2.0, start=20.0, fps=10.0, progress=False, size=(160, 160))
    assert r["frames"] == 20 and r["sim_time"] == pytest.approx(22.0)
    frames = _video_frames(out)
    moved = [not np.array_equal(a, b) for a, b in zip(frames[:9], frames[1:10])]  # within the first 1 s step
    assert sum(moved) >= 8  # vehicles move between engine steps (the old renderer repeated the step's frame)


def test_gif_refuses_an_fps_it_cannot_play_at_true_speed(cross, tmp_path):
    with pytest.raises(ValueError, match="hundredths"):
        render_rollout(cross, "fcfs", tmp_path / "v.gif", duration=2.0, fps=15.0, progress=False)
    for bad in (dict(speed=0.0), dict(speed=float("nan")), dict(fps=-1.0), dict(start=-5.0)):
        with pytest.raises(ValueError):
            render_rollout(cross, "fcfs", tmp_path / "v.mp4", duration=2.0, progress=False, **bad)
    assert not list(tmp_path.iterdir())


# -------------------------------------------------------------------------------- interpolation
def _steps(scenario, steps, controller="fcfs"):
    """(engine, interpolator, [(before, after, tracks)]) of a plain engine run."""
    mode = {"hv_signalized": "signal", "hv_unsignalized": "priority"}.get(controller, "rv")
    eng = make_engine(scenario, duration=float(steps), seed=0, rv_rate=0.6 if mode == "rv" else 0.0, junction_mode=mode,
                      measure_start=0.0)
    ctrl = make_controller(controller) if mode == "rv" else None
    interp = Interpolator(eng.graph, LaneGeometry(eng.graph))
    before = Snapshot.of(eng)
    out = []
    for _ in range(steps):
        eng.step(*ctrl(eng)) if ctrl else eng.step()
        after = Snapshot.of(eng)
        out.append((before, after, interp.step(before, after)))
        before = after
    return eng, interp, out


def test_interpolated_position_lies_between_before_and_after(cross):
    eng, interp, steps = _steps(cross, 60)
    g = eng.graph
    straight = np.diff(g.lane_shape_ptr) == 2
    geo = LaneGeometry(g)
    checked = unshifted = 0
    for before, after, tracks in steps[5:]:
        common, ib, ia = np.intersect1d(before.ids, after.ids, return_indices=True)
        same = (before.lane[ib] == after.lane[ia]) & straight[after.lane[ia]] & (before.pos[ib] > before.length[ib])
        for f in (0.25, 0.5, 0.75):
            front = tracks.front(f)
            assert np.all((front >= np.minimum(tracks.d0, tracks.d1) - 1e-9) & (front <= np.maximum(tracks.d0, tracks.d1) + 1e-9))
            fr = tracks.frame(f)
            shift, _ = tracks.shift(tracks.centre(f))  # the fading sideways shift after entering another lane
            row = {int(v): k for k, v in enumerate(fr.ids.tolist())}
            for v, b, a in zip(common[same].tolist(), ib[same].tolist(), ia[same].tolist()):
                p0, _ = geo.vehicles(before.lane[b:b + 1], before.pos[b:b + 1], before.length[b:b + 1])
                p1, _ = geo.vehicles(after.lane[a:a + 1], after.pos[a:a + 1], after.length[a:a + 1])
                pf = fr.xy[row[v]] - shift[row[v]]
                # on the segment from the before to the after position, at fraction f of it
                np.testing.assert_allclose(pf, p0[0] + f * (p1[0] - p0[0]), atol=1e-6)
                checked += 1
                unshifted += not shift[row[v]].any()
    assert checked > 100 and unshifted > 50


def test_no_vehicle_jumps_between_frames_through_turns_and_lane_entries(colorado):
    """Every drawn move between two frames is at most the distance driven (plus the fading sideways
    shift of an entry onto another lane): turning vehicles follow the junction's lanes, none snaps."""
    eng, interp, steps = _steps(colorado, 150)
    assert not [k for k, v in interp._paths.items() if v is None]  # every lane change followed a lane chain
    changed = sum(int((np.intersect1d(b.ids, a.ids).size and
                       (b.lane[np.isin(b.ids, a.ids)] != a.lane[np.isin(a.ids, b.ids)]).sum())) for b, a, _ in steps)
    assert changed > 500
    assert eng.lane_changes > 0  # lane changes along an edge (6 here), drawn as sideways moves
    geo = LaneGeometry(eng.graph)
    drawn_per_m = geo.shape_len / np.maximum(eng.graph.lane_length, 1e-9)  # shapes are up to 1.8x the nominal length
    last, last_speed, last_scale = None, {}, {}
    worst = 0.0
    for before, after, tracks in steps:
        speed = dict(zip(before.ids.tolist(), before.speed.tolist()))
        speed.update(zip(after.ids.tolist(), after.speed.tolist()))
        # drawn m per engine m on the lanes of each vehicle's track (short internal lanes stretch most)
        row_scale = np.where(np.isfinite(tracks.starts), drawn_per_m[tracks.lanes], 0.0).max(axis=1)
        scale_of = dict(zip(tracks.ids.tolist(), row_scale.tolist()))
        for f in np.arange(10) / 10:
            fr = tracks.frame(f)
            if last is not None:
                common, i0, i1 = np.intersect1d(last.ids, fr.ids, return_indices=True)
                jump = np.hypot(*(fr.xy[i1] - last.xy[i0]).T)
                v = np.array([max(speed[x], last_speed.get(x, 0.0)) for x in common.tolist()])
                scale = np.array([max(scale_of[x], last_scale.get(x, 0.0), 1.0) for x in common.tolist()])
                worst = max(worst, float((jump - (1.15 * scale * v * 0.1 + 0.1)).max(initial=0.0)))
            last = fr
        last_speed, last_scale = speed, scale_of
    assert worst <= 0.0


def test_rendering_does_not_change_the_run(cross, tmp_path):
    """A rendered rollout (with interpolated frames) has exactly the metrics of the same run without rendering."""
    for controller, mode, rv in (("fcfs", "rv", 0.6), ("hv_signalized", "signal", 0.0)):
        r = render_rollout(cross, controller, tmp_path / "v.mp4", duration=40.0, speed=2.0, progress=False, size=(96, 96))
        eng = make_engine(cross, duration=40.0, seed=0, rv_rate=rv, junction_mode=mode, measure_start=0.0)
        eng.run(make_controller(controller) if mode == "rv" else None)
        plain = eng.metrics.summary()
        assert plain["passages"] > 5
        assert r["metrics"].keys() == plain.keys()
        for key, value in plain.items():
            np.testing.assert_array_equal(np.asarray(r["metrics"][key]), np.asarray(value), err_msg=key)


# ---------------------------------------------------------------------------------- network view
def _pairwise_disjoint(boxes):
    return all(not overlaps(a, b) for a, b in itertools.combinations(boxes, 2))


def test_labels_do_not_overlap_on_colorado(colorado):
    from narl_highway.rendering.renderer import NetworkRenderer

    g, inter = colorado.lane_graph("signalized"), colorado.intersections("signalized")
    r = NetworkRenderer(g, inter, 720, 720, view="network")
    boxes = r.label_boxes
    assert len(boxes) == inter.n == 18 and all(b is not None for b in boxes) and r.labels_dropped == 0
    assert _pairwise_disjoint(boxes)
    markers = r.to_px(g.junction_xy[inter.junction])
    for i, b in enumerate(boxes):
        assert b[1] >= r.band and b[3] <= r.H and b[0] >= 0 and b[2] <= r.W  # inside the map, below the HUD
        for j, (x, y) in enumerate(markers.tolist()):
            assert not (b[0] <= x <= b[2] and b[1] <= y <= b[3]), (i, j)  # no number covers a marker


def test_map_plot_numbers_do_not_overlap_on_colorado(colorado, tmp_path):
    from narl_highway.rendering.network_map import network_map_figure, plot_network

    fig, boxes = network_map_figure(colorado)
    assert all(b is not None for b in boxes) and _pairwise_disjoint(boxes)
    fig.canvas.draw()
    ren = fig.canvas.get_renderer()
    ax = fig.axes[0]
    drawn = [t.get_window_extent(ren) for t in ax.texts]
    assert sorted(t.get_text() for t in ax.texts) == sorted(str(i) for i in range(18))
    assert _pairwise_disjoint([(b.x0, b.y0, b.x1, b.y1) for b in drawn])  # as drawn, after the final layout
    out = plot_network(colorado, tmp_path / "map.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_label_placement_in_a_crowd_never_overlaps_and_reports_drops():
    rng = np.random.default_rng(0)
    anchors = rng.uniform(40, 60, size=(30, 2))  # 30 anchors within 20 px
    p = place_labels(anchors, np.full((30, 2), (14.0, 10.0)), bounds=(0, 0, 100, 100), gap=3)
    placed = [b for b in p.boxes if b is not None]
    assert _pairwise_disjoint(placed) and p.dropped and len(placed) + len(p.dropped) == 30
    assert all(0 <= b[0] and b[2] <= 100 and 0 <= b[1] and b[3] <= 100 for b in placed)


@pytest.mark.parametrize("view", ["network", "intersection"])
def test_hud_does_not_cover_the_network(colorado, view):
    from narl_highway.rendering.renderer import NetworkRenderer

    g, inter = colorado.lane_graph("signalized"), colorado.intersections("signalized")
    r = NetworkRenderer(g, inter, 720, 720, view=view, intersection=3 if view == "intersection" else None)
    assert r.band > 40
    px = r.to_px(g.shape_xy)
    if view == "network":
        assert px[:, 1].min() >= r.band  # the whole network lies below the HUD band
    else:
        focus = r.to_px(g.junction_xy[inter.junction[3]])[0]
        assert focus[1] == pytest.approx(r.band + (r.H - r.band) / 2)  # the zoom is centred in the map area
        assert r.scale * 2 * 60.0 == pytest.approx(min(r.W, r.H - r.band))  # zoom_radius fits the map area
    frame = r.render(make_engine(colorado, duration=5.0, seed=0, junction_mode="signal"))
    hud = frame[: r.band - 1].reshape(-1, 3)
    assert len(np.unique(hud, axis=0)) > 2 and not (hud == np.array([96, 96, 100], np.uint8)).all(axis=1).any()  # no road


def test_vehicles_have_a_minimum_drawn_size_at_network_scale(colorado):
    from narl_highway.rendering.interpolation import Frame
    from narl_highway.rendering.renderer import MIN_DOT_RADIUS, NetworkRenderer

    g, inter = colorado.lane_graph("signalized"), colorado.intersections("signalized")
    r = NetworkRenderer(g, inter, 720, 720, view="network")
    assert r.scale < 0.5  # a 5 m car would be under 2.5 px
    snap = Snapshot.of(make_engine(colorado, duration=5.0, seed=0, junction_mode="priority"))
    lane = int(np.flatnonzero(~g.lane_internal)[0])
    xy, h = r.geo.point(np.array([lane]), np.array([g.lane_length[lane] / 2]))

    def frame(n):
        return Frame(time=0.0, ids=np.arange(n), xy=xy[:n], lane=np.full(n, lane), heading=h[:n], length=np.full(n, 5.0), is_rv=np.zeros(n, bool),
                     stopped=np.zeros(n, bool), cmd=np.full(n, -1), hud=snap)

    changed = (r.draw(frame(1)) != r.draw(frame(0))).any(axis=2).sum()
    assert changed >= np.pi * MIN_DOT_RADIUS ** 2 * 0.8 and MIN_DOT_RADIUS >= 3


def test_dummy_video_driver_renders_the_same_frames(cross, tmp_path):
    """SDL's dummy driver makes highway-env's own viewer black; the renderer draws off-screen and is unaffected."""
    script = (
        "import sys, numpy as np; sys.path.insert(0, sys.argv[1]); import nets, pathlib\n"
        "from narl_highway.simulation import make_engine\n"
        "from narl_highway.rendering.renderer import NetworkRenderer\n"
        "sc = nets.cross_scenario(pathlib.Path(sys.argv[2]), rate=0.3)\n"
        "e = make_engine(sc, duration=30.0, seed=0, junction_mode='signal')\n"
        "[e.step() for _ in range(20)]\n"
        "np.save(sys.argv[3], NetworkRenderer(e.graph, e.inter, 200, 200, view='intersection').render(e))\n")
    frames = []
    for i, driver in enumerate((None, "dummy")):
        env = {k: v for k, v in os.environ.items() if k != "SDL_VIDEODRIVER"}
        if driver:
            env["SDL_VIDEODRIVER"] = driver
        (tmp_path / str(i)).mkdir()
        out = tmp_path / f"f{i}.npy"
        subprocess.run([sys.executable, "-c", script, str(Path(__file__).parent), str(tmp_path / str(i)), str(out)],
                       env=env, check=True, timeout=300)
        frames.append(np.load(out))
    assert frames[0].mean() > 20 and np.array_equal(frames[0], frames[1])


# ---------------------------------------------------------------------------------- render errors
def _checkpoint(path: Path, scenario: str = "grid-1x1", obs_dim: int | None = None, **meta) -> Path:
    from narl_highway.agents.config import RainbowConfig
    from narl_highway.agents.rainbow import RainbowAgent
    from narl_highway.agents.train import TrainArgs, checkpoint_metadata, make_env

    args = TrainArgs(scenario=scenario, policy="narl")
    env = make_env(args)
    metadata = {**checkpoint_metadata(env, args), **meta}
    env.close()
    if obs_dim is not None:
        metadata["obs_dim"] = obs_dim
    agent = RainbowAgent(int(metadata["obs_dim"]), 3, RainbowConfig(hidden_sizes=(8,), buffer_capacity=100, batch_size=16, learning_starts=16), seed=0)
    agent.save(path, metadata=metadata, policy_only=True)
    return path


def _render(tmp_path, *extra):
    return runner.invoke(app, ["render", "grid-1x1", "--duration", "2", "--size", "96x96", *extra])


def _clean_error(r, *words):
    assert r.exit_code == 2, r.output
    assert "error:" in r.output and "Traceback" not in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)  # no exception escaped the command
    text = " ".join(r.output.split())  # rich wraps long lines
    for w in words:
        assert w in text, (w, r.output)


def test_render_a_good_checkpoint_works(tmp_path):
    ck = _checkpoint(tmp_path / "good.pt")
    out = tmp_path / "v.mp4"
    r = _render(tmp_path, "--controller", str(ck), "--out", str(out))
    assert r.exit_code == 0, r.output
    assert len(_video_frames(out)) == 20


def test_render_text_or_truncated_checkpoint_is_a_clear_error(tmp_path):
    text = tmp_path / "notes.pt"
    text.write_text("this is not a checkpoint\n")
    _clean_error(_render(tmp_path, "--controller", str(text), "--out", str(tmp_path / "a.mp4")), "notes.pt")
    good = _checkpoint(tmp_path / "good.pt").read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good[: len(good) // 2])
    _clean_error(_render(tmp_path, "--controller", str(cut), "--out", str(tmp_path / "a.mp4")), "cut.pt")
    assert not (tmp_path / "a.mp4").exists()


def test_render_checkpoint_for_another_scenario_of_the_same_observation_size_is_refused(tmp_path):
    ck = _checkpoint(tmp_path / "other.pt", scenario="grid-2x2")  # obs_dim 24 like grid-1x1's
    r = _render(tmp_path, "--controller", str(ck), "--out", str(tmp_path / "a.mp4"))
    _clean_error(r, "other.pt", "scenario='grid-2x2'", "grid-1x1")
    assert not (tmp_path / "a.mp4").exists()


def test_render_checkpoint_with_another_observation_size_is_a_clear_error(tmp_path):
    ck = _checkpoint(tmp_path / "wide.pt", obs_dim=31)
    r = _render(tmp_path, "--controller", str(ck), "--out", str(tmp_path / "a.mp4"))
    _clean_error(r, "wide.pt", "obs_dim=31", "obs_dim=24")


def test_render_unwritable_output_fails_before_simulating(tmp_path, monkeypatch):
    from narl_highway.envs.base import NarlEnv

    def no_simulation(*a, **k):
        raise AssertionError("simulated before checking the output path")

    monkeypatch.setattr(NarlEnv, "step", no_simulation)
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    _clean_error(_render(tmp_path, "--out", str(blocker / "v.mp4")), "cannot write", "v.mp4")
    (tmp_path / "adir.mp4").mkdir()
    _clean_error(_render(tmp_path, "--out", str(tmp_path / "adir.mp4")), "is a directory")
    with pytest.raises(ValueError, match="cannot write"):
        render_rollout("grid-1x1", "fcfs", blocker / "v.gif", duration=2.0, progress=False)


def test_a_failed_render_leaves_no_half_file_and_keeps_the_old_video(cross, tmp_path, monkeypatch):
    from narl_highway.rendering.renderer import NetworkRenderer

    out = tmp_path / "v.mp4"
    out.write_bytes(b"the previous video")
    calls = {"n": 0}
    draw = NetworkRenderer.draw

    def failing(self, frame, note=""):
        calls["n"] += 1
        if calls["n"] > 5:
            raise RuntimeError("disk full")
        return draw(self, frame, note)

    monkeypatch.setattr(NetworkRenderer, "draw", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        render_rollout(cross, "fcfs", out, duration=5.0, progress=False, size=(96, 96))
    assert out.read_bytes() == b"the previous video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]  # no temporary file left
    monkeypatch.setattr(NetworkRenderer, "draw", draw)
    render_rollout(cross, "fcfs", out, duration=1.0, progress=False, size=(96, 96))
    assert len(_video_frames(out)) == 10 and sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]
