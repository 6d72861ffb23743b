"""No run is lost or half-written: `narl train` refuses a folder that holds a run, a
resumed run's TensorBoard has no scalars of the discarded timeline, a checkpoint and its
training state are one file, an isolated SUMO child dies with its parent, and bad
``train`` input gets one clear error."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from narl_highway.agents.config import RainbowConfig
from narl_highway.agents.train import TrainArgs, train
from narl_highway.cli import app

runner = CliRunner()
TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent

TINY = dict(hidden_sizes=(16,), buffer_capacity=1000, learning_starts=16, batch_size=8, env_steps_per_iteration=10,
            target_update_period=50)
# the same tiny run through the command line (10 decision steps per iteration)
CLI_TINY = ["train", "--scenario", "grid-1x1", "--iterations", "1", "--steps-per-iteration", "10", "--duration", "100",
            "--warmup", "20", "--learning-starts", "16", "--buffer-capacity", "1000", "--batch-size", "8",
            "--hidden", "16", "--device", "cpu", "--checkpoint-every", "1"]


def _said(result) -> str:
    """The command's output on one line (rich wraps it at the terminal width)."""
    return " ".join(result.output.split())


def _args(run_dir, iterations=2, **kw) -> TrainArgs:
    return TrainArgs(scenario="grid-1x1", iterations=iterations, run_dir=str(run_dir), duration=100.0, device="cpu",
                     checkpoint_every=1, env={"warmup": 20.0}, rainbow=RainbowConfig(**TINY), **kw)


class SimulatedKill(BaseException):
    """Stands for SIGKILL at a chosen point: nothing after it runs."""


def _kill_at_checkpoint(monkeypatch, n: int) -> None:
    """The ``n``-th checkpoint save dies before anything of it is written."""
    from narl_highway.agents.rainbow import RainbowAgent

    real, calls = RainbowAgent.save, []

    def save(self, path, *a, **k):
        if Path(path).name == "checkpoint.pt":
            calls.append(path)
            if len(calls) == n:
                raise SimulatedKill
        return real(self, path, *a, **k)

    monkeypatch.setattr(RainbowAgent, "save", save)


# ---------------------------------------------------------------- 1. a run is never overwritten
def test_train_twice_in_the_default_run_dir_refuses_and_keeps_the_first_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, CLI_TINY)
    assert r.exit_code == 0, r.output
    run = tmp_path / "runs" / "grid-1x1-narl-s0"
    files = {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert Path("checkpoint.pt") in files and any(p.parts[0] == "tb" for p in files)

    r = runner.invoke(app, CLI_TINY)  # the same command again
    out = _said(r)
    assert r.exit_code == 2 and "error:" in out and "already holds a run" in out, out
    assert "runs/grid-1x1-narl-s0" in out and "--resume" in out and "--overwrite" in out
    assert {p.relative_to(run): p.read_bytes() for p in run.rglob("*") if p.is_file()} == files  # untouched

    r = runner.invoke(app, CLI_TINY + ["--resume", "--overwrite"])
    assert r.exit_code == 2 and "error:" in r.output and "both" in _said(r), r.output

    (run / "notes.txt").write_text("mine")  # not the run's: --overwrite leaves it alone
    old_events = {p.name for p in (run / "tb").iterdir()}
    r = runner.invoke(app, CLI_TINY + ["--overwrite"])
    assert r.exit_code == 0, r.output
    assert (run / "notes.txt").read_text() == "mine"
    assert (run / "checkpoint.pt").is_file() and (run / "policy.pt").is_file()
    new_events = {p.name for p in (run / "tb").iterdir()}
    assert new_events and not new_events & old_events  # the old run's logs are gone, not mixed in


def test_a_folder_with_only_tensorboard_logs_is_a_run_too(tmp_path):
    run = tmp_path / "run"
    (run / "tb").mkdir(parents=True)
    (run / "tb" / "events.out.tfevents.1.host.1.0").write_bytes(b"x")  # a run killed before its first checkpoint
    with pytest.raises(ValueError, match=f"(?s){run}.*already holds a run.*overwrite"):
        train(_args(run, iterations=1), progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "readme.txt").write_text("no run here")
    assert train(_args(tmp_path / "other", iterations=1), progress=False)["global_step"] == 10


# --------------------------------------------------- 2. TensorBoard after a kill and --resume
def test_resume_purges_the_tensorboard_scalars_of_the_discarded_timeline(tmp_path, monkeypatch):
    import torch.utils.tensorboard as tbmod
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    class FlushingWriter(tbmod.SummaryWriter):
        """Every scalar on disk at once, as a long run's are when it is killed (flush every 120 s)."""

        def add_scalar(self, *a, **k):
            super().add_scalar(*a, **k)
            self.flush()

    monkeypatch.setattr(tbmod, "SummaryWriter", FlushingWriter)
    run = tmp_path / "run"
    with monkeypatch.context() as m:
        _kill_at_checkpoint(m, 2)  # iteration 2 logged its scalars (step 20), then the kill
        with pytest.raises(SimulatedKill):
            train(_args(run, iterations=2), progress=False)
    # the resumed run starts later: its event file sorts after the killed run's (as by their timestamps)
    for p in (run / "tb").iterdir():
        parts = p.name.split(".")  # events.out.tfevents.<time>.<host>.<pid>.<n>
        parts[3] = f"{int(parts[3]) - 10:010d}"
        p.rename(p.with_name(".".join(parts)))
    r = train(_args(run, iterations=2, resume=True), progress=False)
    assert r["global_step"] == 20
    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    for tag in ("charts/buffer_size", "charts/env_steps_per_s"):
        steps = [e.step for e in acc.Scalars(tag)]
        assert steps == [10, 20], (tag, steps)  # step 20 once: the killed timeline's is purged


# --------------------------------------------- 3. checkpoint and training state: one atomic unit
def test_a_kill_between_the_checkpoint_and_its_state_cannot_resume_mismatched(tmp_path, monkeypatch):
    import narl_highway.agents.train as train_mod

    run = tmp_path / "run"
    real = train_mod.atomic_write_text

    def write(path, text):
        if Path(path).name == "state.json" and json.loads(text)["iteration"] == 2:
            raise SimulatedKill  # the checkpoint of iteration 2 is on disk, its state is not
        return real(path, text)

    with monkeypatch.context() as m:
        m.setattr(train_mod, "atomic_write_text", write)
        with pytest.raises(SimulatedKill):
            train(_args(run, iterations=3), progress=False)
    r = train(_args(run, iterations=3, resume=True), progress=False)
    # the weights on disk are iteration 2's: training goes on from iteration 2, not 1
    assert r["start_iteration"] == 2 and r["global_step"] == 30
    assert json.loads((run / "state.json").read_text())["iteration"] == 3


def test_a_run_in_the_two_file_format_still_resumes_and_shipped_policies_load(tmp_path):
    import torch

    from narl_highway.agents.policy import PolicyController
    from narl_highway.fileio import atomic_write_text

    run = tmp_path / "run"
    train(_args(run, iterations=1), progress=False)
    # rewrite it as the earlier format wrote it: no training state in the checkpoint, state.json beside it
    payload = torch.load(run / "checkpoint.pt", weights_only=True)
    state = payload.pop("train_state", None) or json.loads((run / "state.json").read_text())
    torch.save(payload, run / "checkpoint.pt")
    atomic_write_text(run / "state.json", json.dumps(state))
    r = train(_args(run, iterations=2, resume=True), progress=False)
    assert r["start_iteration"] == 1 and r["global_step"] == 20
    for name in ("colorado_narl.pt", "colorado_local_rl.pt"):  # what evaluate and render load
        policy = PolicyController(REPO / "checkpoints" / name, device="cpu")
        assert policy.metadata["scenario"] == "colorado_springs" and policy.agent.obs_dim > 0


# ------------------------------------------------ 4. an isolated SUMO child dies with its parent
def sumo_child_that_hangs(pid_file: str) -> None:
    """Holds a libsumo simulation, as a validate run does, then never returns."""
    from narl_highway.scenario import load_scenario
    from narl_highway.validation.sumo_runtime import sumo_command

    import libsumo

    libsumo.start(sumo_command(load_scenario("grid-1x1").net_path("signalized"), None))
    libsumo.simulationStep()
    Path(pid_file).write_text(str(os.getpid()))
    time.sleep(600)


def _gone(pid: int) -> bool:
    """Not running: no such process, or a zombie (PID 1 here need not reap orphans)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def _kill_parent_and_watch(tmp_path, script: str) -> None:
    """Start ``script`` (a parent whose child writes its pid to ``$PID_FILE``), SIGKILL the
    parent once the child runs, and assert that the child is gone within a few seconds."""
    pid_file = tmp_path / "pid"
    env = {**os.environ, "PID_FILE": str(pid_file),
           "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=tmp_path)
    child = None
    try:
        deadline = time.monotonic() + 120
        while not (pid_file.exists() and pid_file.read_text()):
            assert parent.poll() is None, "the parent ended before its child started"
            assert time.monotonic() < deadline, "the child did not start"
            time.sleep(0.1)
        child = int(pid_file.read_text())
        assert not _gone(child)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        for _ in range(100):  # up to about 10 s
            if _gone(child):
                break
            time.sleep(0.1)
        assert _gone(child), f"child {child} still runs after its parent {parent.pid} was killed"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        if child is not None and not _gone(child):
            os.kill(child, signal.SIGKILL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_an_isolated_sumo_child_dies_with_its_killed_parent(tmp_path):
    pytest.importorskip("libsumo")
    _kill_parent_and_watch(tmp_path, textwrap.dedent("""
        import os
        from narl_highway.validation.isolation import run_isolated
        from test_data_safety import sumo_child_that_hangs
        run_isolated(sumo_child_that_hangs, {"pid_file": os.environ["PID_FILE"]}, timeout=600)
    """))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_parent_watchdog_alone_ends_an_orphaned_child(tmp_path):
    """The fallback where the kernel's parent-death signal is not available."""
    child = textwrap.dedent("""
        import os, pathlib
        from narl_highway.validation.isolation import _watch_parent
        parent = os.getppid()
        pathlib.Path(os.environ["PID_FILE"]).write_text(str(os.getpid()))
        _watch_parent(parent, interval_s=0.1)
    """)
    _kill_parent_and_watch(tmp_path, textwrap.dedent(f"""
        import subprocess, sys, time
        subprocess.Popen([sys.executable, "-c", {child!r}])
        time.sleep(600)
    """))


# ------------------------------------------------------------------- 5. bad train input
def test_train_refuses_bad_run_dirs_and_an_empty_resume(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for rd in (a_file, a_file / "sub"):
        r = runner.invoke(app, CLI_TINY + ["--run-dir", str(rd)])
        out = _said(r)
        assert r.exit_code == 2 and "error:" in out and "a_file" in out and "not a folder" in out, out
    (tmp_path / "empty").mkdir()
    for rd in (tmp_path / "empty", tmp_path / "missing"):
        r = runner.invoke(app, CLI_TINY + ["--run-dir", str(rd), "--resume"])
        out = _said(r)
        assert r.exit_code == 2 and "error:" in out and "nothing to resume" in out and str(rd) in out, out
    assert not (tmp_path / "missing").exists() and not list((tmp_path / "empty").iterdir())


def test_resume_refuses_network_options_that_differ_from_the_run(tmp_path):
    rd = str(tmp_path / "run")
    assert runner.invoke(app, CLI_TINY + ["--run-dir", rd]).exit_code == 0
    before = (tmp_path / "run" / "checkpoint.pt").read_bytes()
    resume = CLI_TINY + ["--run-dir", rd, "--resume", "--iterations", "2"]
    for option, value, saved in (("--hidden", "32,32", "16"), ("--gamma", "0.9", "0.99"),
                                 ("--batch-size", "4", "8"), ("--steps-per-iteration", "20", "10")):
        args = list(resume)
        if option in args:
            args[args.index(option) + 1] = value
        else:
            args += [option, value]
        r = runner.invoke(app, args)
        assert r.exit_code == 2 and "error:" in r.output, r.output
        out = _said(r)
        assert option in out and saved in out and value.split(",")[0] in out, out
    assert (tmp_path / "run" / "checkpoint.pt").read_bytes() == before
    r = runner.invoke(app, resume)  # the same options: it goes on
    assert r.exit_code == 0, r.output


def test_train_refuses_rv_rate_zero(tmp_path):
    r = runner.invoke(app, CLI_TINY + ["--run-dir", str(tmp_path / "run"), "--rv-rate", "0"])
    out = _said(r)
    assert r.exit_code == 2 and "error:" in out and "rv_rate" in out and "no RVs" in out, out
    assert not (tmp_path / "run").exists()
