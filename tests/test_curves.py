"""agents/curves.py: training curves read back from TensorBoard, drawn against transitions."""
from __future__ import annotations

import numpy as np
import pytest

from narl_highway.agents.curves import main, read_curves, rolling


def _run(tmp_path, name, points):
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / name
    w = SummaryWriter(str(run / "tb"))
    for step, wait, passages in points:
        w.add_scalar("by_transitions/episode_mean_waiting", wait, step)
        w.add_scalar("by_transitions/episode_passages", passages, step)
    w.close()
    return run


def test_curves_are_read_back_against_transitions_and_plotted(tmp_path, capsys):
    a = _run(tmp_path, "a", [(100, 10.0, 50), (200, 8.0, 60), (300, 6.0, 70)])
    b = _run(tmp_path, "b", [(150, 12.0, 40), (300, 9.0, 45)])
    x, y = read_curves(a)["episode_mean_waiting"]
    assert x.tolist() == [100, 200, 300] and y.tolist() == [10.0, 8.0, 6.0]
    out = tmp_path / "c.png"
    main([str(a), str(b), "--labels", "one,eight", "--out", str(out), "--window", "2"])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    assert "one: 3 episodes to 300 transitions, episode_mean_waiting 7.00, episode_passages 65.00" in text


def test_rolling_mean_and_clear_errors(tmp_path):
    np.testing.assert_allclose(rolling(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing"), "--out", str(tmp_path / "x.png")])
    with pytest.raises(SystemExit):
        main([str(tmp_path), str(tmp_path), "--labels", "one", "--out", str(tmp_path / "x.png")])
