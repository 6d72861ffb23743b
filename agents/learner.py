"""The learning half of training: the replay buffer, the gradient updates and their schedule.

``UpdateSchedule`` says how many updates are due after a vector step:

* ``replay_ratio`` R set (the default): R gradient samples per stored transition, so
  ``stored * R / batch_size`` updates (a fractional credit carries over); the ratio no
  longer depends on how many transitions a decision step yields (about 30 on Colorado,
  3 on grid-2x2);
* ``replay_ratio`` None: the trainer before it, one update every ``train_frequency``
  decision steps.

Both count only once the buffer holds ``learning_starts`` transitions.

Two learners with one interface (``add``, ``update``, ``policy``, ``save``, ``close``):

* :class:`SyncLearner` (``--actor-learner off``, the default): the agent in this process;
  same seed, same result;
* :class:`AsyncLearner` (``--actor-learner on``): a learner process owns the replay and
  the optimizer and runs the updates while this (actor) process steps the envs and acts
  with a copy of the online network, refreshed from shared memory every
  ``sync_every`` updates. Two cores work at once; not bit-reproducible (when a weight
  refresh lands depends on timing). The actor waits when the learner falls more than
  ``max_lag`` updates behind, so the replay ratio holds; at ``save`` and ``close`` it
  waits for every due update. The learner process is started with ``spawn`` (safe with
  torch and CUDA), so a script that trains this way needs the ``if __name__ ==
  "__main__":`` guard (the ``narl`` command has it).
"""
from __future__ import annotations

import math
import queue as queue_mod
from typing import Any


class UpdateSchedule:
    def __init__(self, cfg) -> None:
        self.ratio = cfg.replay_ratio
        self.batch_size, self.every, self.starts = int(cfg.batch_size), int(cfg.train_frequency), int(cfg.learning_starts)
        self.credit = 0.0

    def due(self, global_step: int, stored: int, buffer_len: int) -> int:
        """Updates due after a decision step that stored ``stored`` transitions."""
        if buffer_len < self.starts:
            return 0
        if self.ratio is None:
            return int(global_step % self.every == 0)
        self.credit += stored * float(self.ratio) / self.batch_size
        k = int(math.floor(self.credit))
        self.credit -= k
        return k


def make_replay(cfg, obs_dim: int, seed: int, device):
    """The replay buffer: numpy sum trees on CPU, tensors on the device on a GPU."""
    if device.type == "cuda":
        from .replay_device import DeviceReplayBuffer

        return DeviceReplayBuffer(cfg.buffer_capacity, obs_dim, alpha=cfg.per_alpha, eps=cfg.per_eps, seed=seed,
                                  device=device)
    from .replay import PrioritizedReplayBuffer

    return PrioritizedReplayBuffer(cfg.buffer_capacity, obs_dim, alpha=cfg.per_alpha, eps=cfg.per_eps, seed=seed)


class SyncLearner:
    """Agent, replay and updates in this process."""

    def __init__(self, agent, cfg, obs_dim: int, seed: int) -> None:
        self.agent, self.cfg = agent, cfg
        self.buffer = make_replay(cfg, obs_dim, seed, agent.device)
        self.last: dict[str, float] = {}

    @property
    def policy(self):
        return self.agent

    @property
    def num_updates(self) -> int:
        return self.agent.num_updates

    def __len__(self) -> int:
        return len(self.buffer)

    def add(self, batch) -> int:
        if len(batch):
            self.buffer.add_batch(**batch.replay_kwargs())
        return len(batch)

    def update(self, k: int, beta: float) -> None:
        if k:
            self.last = self.agent.train_steps(self.buffer, beta, k)

    def save(self, path, **kwargs) -> None:
        self.agent.save(path, **kwargs)

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------------------
def _learner_main(cfg_dict, obs_dim, n_actions, seed, resume_path, device, inbox, outbox, shared, lock, version,
                  done, stats, sync_every) -> None:
    """The learner process: store what comes in, run the due updates, publish the weights."""
    import torch

    from .config import RainbowConfig
    from .rainbow import RainbowAgent

    torch.set_num_threads(1)
    cfg = RainbowConfig.from_dict(cfg_dict)
    agent = (RainbowAgent.load(resume_path, device=device) if resume_path
             else RainbowAgent(obs_dim, n_actions, cfg, seed=seed))
    buffer = make_replay(cfg, obs_dim, seed + 1, agent.device)
    due, beta, since_sync = 0, cfg.per_beta0, 0
    outbox.put(("ready", None))

    def publish() -> None:
        with lock:
            for name, t in agent.online.state_dict().items():
                shared[name].copy_(t.detach().to("cpu"))
            version.value += 1

    try:
        while True:
            try:
                msg = inbox.get(block=due == 0)  # block only when there is nothing to learn
            except queue_mod.Empty:
                msg = None
            if msg is not None:
                kind = msg[0]
                if kind == "data":
                    _, kwargs, k, beta = msg
                    if kwargs is not None:
                        buffer.add_batch(**kwargs)
                    due += k
                elif kind == "save":
                    _, path, kwargs = msg
                    agent.save(path, **kwargs)
                    outbox.put(("saved", path))
                elif kind == "stop":
                    outbox.put(("stopped", None))
                    return
                continue
            k = min(due, sync_every - since_sync)
            metrics = agent.train_steps(buffer, beta, k)
            due -= k
            since_sync += k
            with lock:
                done.value += k
                stats[0], stats[1] = metrics["loss"], metrics["mean_q"]
            if since_sync >= sync_every:
                publish()
                since_sync = 0
    except BaseException as exc:  # the actor must not wait forever on a dead learner
        outbox.put(("error", f"{type(exc).__name__}: {exc}"))
        raise


class AsyncLearner:
    """A learner process; this process acts with a copy of its online network."""

    def __init__(self, agent, cfg, obs_dim: int, seed: int, resume_path=None, sync_every: int = 8,
                 max_lag: int = 32) -> None:
        import torch.multiprocessing as mp

        self.agent, self.cfg = agent, cfg  # this process's copy: acting only
        self.sync_every, self.max_lag = int(sync_every), int(max_lag)
        ctx = mp.get_context("spawn")
        self._shared = {k: v.detach().clone().to("cpu").share_memory_() for k, v in agent.online.state_dict().items()}
        self._lock, self._version = ctx.Lock(), ctx.Value("q", 0, lock=False)
        self._done, self._stats = ctx.Value("q", agent.num_updates, lock=False), ctx.Array("d", 2, lock=False)
        self._seen = 0
        self._inbox, self._outbox = ctx.Queue(), ctx.Queue()
        self._requested = agent.num_updates
        self._size = 0
        self._proc = ctx.Process(target=_learner_main, daemon=True, args=(
            cfg.to_dict(), obs_dim, agent.n_actions, seed, None if resume_path is None else str(resume_path),
            str(agent.device), self._inbox, self._outbox, self._shared, self._lock, self._version, self._done,
            self._stats, self.sync_every))
        self._proc.start()
        while (msg := self._check(block=True, timeout=1.0)) is None or msg[0] != "ready":
            pass  # the learner is up (torch imported, agent built) before the first step is timed

    @property
    def policy(self):
        """The acting copy, refreshed with the learner's latest published weights."""
        if self._version.value != self._seen:
            with self._lock:
                self._seen = self._version.value
                self.agent.online.load_state_dict(self._shared)
        return self.agent

    @property
    def num_updates(self) -> int:
        return int(self._done.value)

    @property
    def last(self) -> dict[str, float]:
        return {"loss": float(self._stats[0]), "mean_q": float(self._stats[1])} if self.num_updates else {}

    def __len__(self) -> int:
        return min(self._size, self.cfg.buffer_capacity)

    def add(self, batch) -> int:
        if len(batch):
            self._inbox.put(("data", batch.replay_kwargs(), 0, 0.0))
            self._size += len(batch)
        return len(batch)

    def update(self, k: int, beta: float) -> None:
        if k:
            self._inbox.put(("data", None, int(k), float(beta)))
            self._requested += int(k)
        self._wait(self.max_lag)

    def _wait(self, lag: int) -> None:
        import time

        while self._requested - self._done.value > lag:
            self._check()
            time.sleep(0.002)  # the learner runs on the other core: poll, do not spin

    def _check(self, block: bool = False, timeout: float | None = None):
        try:
            msg = self._outbox.get(block=block, timeout=timeout)
        except queue_mod.Empty:
            if not self._proc.is_alive():
                raise RuntimeError("the learner process died (see its traceback above)") from None
            return None
        if msg[0] == "error":
            raise RuntimeError(f"the learner process failed: {msg[1]}")
        return msg

    def save(self, path, **kwargs: Any) -> None:
        self._wait(0)
        self._inbox.put(("save", str(path), kwargs))
        while (msg := self._check(block=True, timeout=1.0)) is None or msg[0] != "saved":
            pass

    def close(self) -> None:
        if self._proc.is_alive():
            self._inbox.put(("stop",))
            self._proc.join(timeout=30)
        if self._proc.is_alive():
            self._proc.terminate()


__all__ = ["AsyncLearner", "SyncLearner", "UpdateSchedule", "make_replay"]
