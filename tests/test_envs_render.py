"""Headless rendering: frames, sub-step frames, lane geometry, rollout videos."""
from __future__ import annotations

import os

import numpy as np
import pytest

import nets
from narl_highway.envs import NO_ACTION, NarlEnv
from narl_highway.rendering.geometry import LaneGeometry


@pytest.fixture(scope="module")
def cross(tmp_path_factory):
    return nets.cross_scenario(tmp_path_factory.mktemp("cross"), rate=0.1)


def _not_blank(frame):
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.mean() > 20 and frame.std() > 10  # neither black nor a flat fill
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20


def test_no_dummy_video_driver_is_forced():
    assert os.environ.get("SDL_VIDEODRIVER") != "dummy"


def test_lane_geometry_interpolates_along_shapes(cross):
    g = cross.lane_graph("signalized")
    geo = LaneGeometry(g)
    lanes = np.arange(g.n_lanes)
    start, _ = geo.point(lanes, np.zeros(g.n_lanes))
    end, _ = geo.point(lanes, g.lane_length)
    for ln in range(g.n_lanes):
        shp = g.lane_shape(ln)
        np.testing.assert_allclose(start[ln], shp[0], atol=1e-6)
        np.testing.assert_allclose(end[ln], shp[-1], atol=1e-6)
    # a straight normal lane: the midpoint and its heading
    ln = int(np.flatnonzero(~g.lane_internal)[0])
    shp = g.lane_shape(ln)
    mid, h = geo.point(np.array([ln]), np.array([g.lane_length[ln] / 2]))
    if len(shp) == 2:
        np.testing.assert_allclose(mid[0], shp.mean(axis=0), atol=0.5)
        d = shp[1] - shp[0]
        assert h[0] == pytest.approx(np.arctan2(d[1], d[0]))


@pytest.mark.parametrize("view", ["network", "intersection"])
def test_render_returns_a_non_black_rgb_frame(cross, view):
    env = NarlEnv({"scenario": cross, "duration": 60.0, "warmup": 0.0, "decision_interval": 2.0,
                   "render": {"view": view, "intersection": "B1" if view == "intersection" else None,
                              "width": 320, "height": 240}}, render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    assert len(env.render_frames) == info["sub_steps"]
    for _ in range(10):
        obs, r, term, trunc, info = env.step(np.where(info["action_mask"], 1, NO_ACTION))
        assert len(env.render_frames) == info["sub_steps"] >= 2  # a frame per engine sub-step
    frame = env.render()
    assert frame.shape == (240, 320, 3)
    _not_blank(frame)
    _not_blank(env.render_frames[-1])
    env.close()
    env.close()


def test_render_signalized_and_without_render_mode(cross):
    env = NarlEnv({"scenario": cross, "duration": 60.0, "warmup": 0.0, "junction_mode": "signal", "rv_rate": 0.3,
                   "render": {"view": "intersection", "width": 256, "height": 256, "substep_frames": False}},
                  render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.full(env.max_rvs, NO_ACTION))
    assert env.render_frames == []
    _not_blank(env.render())
    plain = NarlEnv({"scenario": cross, "duration": 60.0, "warmup": 0.0})
    plain.reset(seed=0)
    with pytest.warns(UserWarning):
        assert plain.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        NarlEnv({"scenario": cross, "duration": 60.0, "warmup": 0.0}, render_mode="human")


@pytest.mark.parametrize("suffix, controller", [(".gif", "fcfs"), (".mp4", "hv_signalized")])
def test_render_rollout_writes_a_video(cross, tmp_path, suffix, controller):
    import imageio.v2 as iio

    from narl_highway.rendering.video import render_rollout

    out = tmp_path / f"roll{suffix}"
    res = render_rollout(cross, controller, out, duration=12.0, zoom_intersection=0 if suffix == ".gif" else None,
                         progress=False, size=(160, 160))
    assert res["frames"] == 120  # 12 s at 10 fps, real time (frames between steps interpolated)
    assert res["fps_achieved"] > 0 and res["fps"] == 10.0
    assert out.exists() and out.stat().st_size > 0
    if suffix == ".gif":
        frames = iio.mimread(out)
    else:  # the ffmpeg reader reports len() = inf: iterate instead of list()
        frames = [f for f in iio.get_reader(str(out), format="FFMPEG")]
    assert len(frames) == 120
    _not_blank(np.asarray(frames[-1])[..., :3])
    with pytest.raises(ValueError, match=".mp4 or .gif"):
        render_rollout(cross, "fcfs", tmp_path / "x.avi", duration=5.0, progress=False)
    with pytest.raises(ValueError, match="unknown controller"):
        render_rollout(cross, "psychic", tmp_path / "x.gif", duration=5.0, progress=False)
