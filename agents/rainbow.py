"""Rainbow DQN agent (Hessel et al. 2018): one policy shared by every RV.

Pieces: dueling C51 network with noisy layers (``network.py``), double-Q n-step
distributional target (``distributional.py``), prioritized replay (``replay.py``,
priorities = per-sample KL divergence between target and predicted distributions).

    agent = RainbowAgent(obs_dim, n_actions, cfg)
    actions = agent.act(obs_batch, action_mask)        # one forward pass for all RVs
    metrics, priorities = agent.learn(buffer.sample(cfg.batch_size, beta))
    buffer.update_priorities(batch["indices"], priorities)   # or: agent.train_step(buffer, beta)

Noise: the online network's noise is resampled after every gradient update (so acting
between updates uses one fixed perturbed policy), the target network's noise before
each target computation. ``act(..., deterministic=True)`` uses the mean weights.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from ..fileio import atomic_write_bytes
from .config import RainbowConfig
from .distributional import project_distribution
from .network import RainbowNetwork

CHECKPOINT_FORMAT = "narl_highway.agents.rainbow/1"
_REQUIRED_KEYS = ("format", "config", "obs_dim", "n_actions", "metadata", "online", "target", "optimizer")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used."""


class CheckpointMismatchError(CheckpointError):
    """A valid checkpoint made for another observation size, action space or scenario."""


class CheckpointCorruptError(CheckpointError):
    """A file that is not a readable RainbowAgent checkpoint (truncated, corrupt, other)."""


def resolve_device(spec: str | torch.device = "auto") -> torch.device:
    """"auto" -> CUDA if available else CPU; "cpu"; "cuda" / "cuda:N" (error without GPU)."""
    if isinstance(spec, torch.device):
        spec = str(spec)
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if spec == "cpu":
        return torch.device("cpu")
    if spec == "cuda" or (isinstance(spec, str) and spec.startswith("cuda:") and spec[5:].isdigit()):
        if not torch.cuda.is_available():
            raise RuntimeError(
                f"device {spec!r} requested but no CUDA GPU is available to torch "
                f"{torch.__version__} (torch.cuda.is_available() is False); "
                'use device="cpu" or "auto"'
            )
        if ":" in spec and int(spec[5:]) >= torch.cuda.device_count():
            raise RuntimeError(f"device {spec!r} requested but only {torch.cuda.device_count()} GPU(s) visible")
        return torch.device(spec)
    raise ValueError(f'unknown device {spec!r}: use "auto", "cpu", "cuda" or "cuda:N"')


def _check_metadata(obj: Any, where: str = "metadata") -> None:
    """Metadata must be plain data (loadable with torch.load(weights_only=True))."""
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _check_metadata(v, f"{where}[{i}]")
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: keys must be str, got {k!r}")
            _check_metadata(v, f"{where}[{k!r}]")
        return
    raise TypeError(f"{where}: {type(obj).__name__} is not plain data (str/int/float/bool/None/list/tuple/dict)")


class RainbowAgent:
    def __init__(self, obs_dim: int, n_actions: int, cfg: RainbowConfig | None = None, seed: int | None = None) -> None:
        self.cfg = (cfg if cfg is not None else RainbowConfig()).validate()
        self.obs_dim = int(obs_dim)
        self.n_actions = int(n_actions)
        self.seed = int(self.cfg.seed if seed is None else seed)
        self.device = resolve_device(self.cfg.device)

        # initialize on CPU under a private RNG state: same weights on every device,
        # and the global torch RNG is left untouched
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.online = RainbowNetwork(self.obs_dim, self.n_actions, self.cfg)
            self.target = RainbowNetwork(self.obs_dim, self.n_actions, self.cfg)
        self.target.load_state_dict(self.online.state_dict())
        self.online.to(self.device)
        self.target.to(self.device)
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.noise_generator = torch.Generator(device=self.device)
        self.noise_generator.manual_seed(self.seed + 1)
        self.online.reset_noise(self.noise_generator)
        self.target.reset_noise(self.noise_generator)

        # fused: one kernel for every parameter, the same Adam (measured 4x cheaper a step on CPU
        # for the 3x512 network, about 15 % of an update)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=self.cfg.lr, eps=self.cfg.adam_eps, fused=True)
        self.num_updates = 0
        self.support = self.online.support
        self.metadata: dict[str, Any] = {}  # filled by load() with the checkpoint's metadata
        self.train_state: dict[str, Any] | None = None  # filled by load(): the training loop's state, if saved

    # ----------------------------------------------------------------------------------
    def _tensor(self, x, dtype: torch.dtype) -> torch.Tensor:
        if isinstance(x, torch.Tensor):
            return x.to(device=self.device, dtype=dtype)
        return torch.as_tensor(np.asarray(x), dtype=dtype, device=self.device)

    def reset_noise(self) -> None:
        """Resample the noise of both networks."""
        self.online.reset_noise(self.noise_generator)
        self.target.reset_noise(self.noise_generator)

    def sync_target(self) -> None:
        """Hard copy online -> target (noise buffers too)."""
        self.target.load_state_dict(self.online.state_dict())

    @torch.no_grad()
    def q_values(self, obs_batch, deterministic: bool = False) -> torch.Tensor:
        """Online Q-values [B, n_actions] (mean weights when ``deterministic``)."""
        obs = self._tensor(obs_batch, torch.float32).reshape(-1, self.obs_dim)
        was_training = self.online.training
        self.online.train(not deterministic)
        try:
            return self.online.q_values(obs)
        finally:
            self.online.train(was_training)

    @torch.no_grad()
    def act(self, obs_batch, action_mask=None, deterministic: bool = False) -> np.ndarray:
        """Greedy actions (int64 [B]) for a batch of agents in one forward pass.

        ``action_mask`` bool [B, n_actions]: False actions are never chosen; a row with
        no legal action is an error. Exploration comes from the noisy layers; with
        ``deterministic=True`` the mean weights are used (evaluation)."""
        obs = self._tensor(obs_batch, torch.float32).reshape(-1, self.obs_dim)
        if obs.shape[0] == 0:
            return np.zeros(0, dtype=np.int64)
        q = self.q_values(obs, deterministic=deterministic)
        if action_mask is not None:
            mask = self._tensor(action_mask, torch.bool).reshape(q.shape)
            if not bool(mask.any(dim=1).all()):
                raise ValueError("action_mask has a row with no legal action")
            q = q.masked_fill(~mask, -math.inf)
        return q.argmax(dim=1).cpu().numpy().astype(np.int64)

    # ----------------------------------------------------------------------------------
    def learn(self, batch: Mapping[str, Any]) -> tuple[dict[str, float], np.ndarray]:
        """One gradient update on a (prioritized) batch.

        ``batch``: obs, actions, rewards (n-step returns), next_obs, discounts (gamma^k,
        0 if terminal), optional weights (IS weights, default 1) and next_action_mask.
        Returns (metrics, priorities): metrics loss / mean_q / grad_norm / num_updates /
        target_synced, and per-sample priorities = KL(target || prediction), numpy
        float64 [B] (Rainbow's choice; the loss itself is the IS-weighted cross-entropy,
        which has the same gradient)."""
        metrics, kl = self._learn(batch)
        return self._floats(metrics), kl.cpu().numpy().astype(np.float64)

    @staticmethod
    def _floats(metrics: Mapping[str, Any]) -> dict[str, float]:
        return {k: float(v.item() if isinstance(v, torch.Tensor) else v) for k, v in metrics.items()}

    def _learn(self, batch: Mapping[str, Any]) -> tuple[dict[str, Any], torch.Tensor]:
        """``learn`` with the metrics and priorities left as tensors (no device sync)."""
        obs = self._tensor(batch["obs"], torch.float32).reshape(-1, self.obs_dim)
        bsz = obs.shape[0]
        next_obs = self._tensor(batch["next_obs"], torch.float32).reshape(bsz, self.obs_dim)
        actions = self._tensor(batch["actions"], torch.int64).reshape(bsz)
        rewards = self._tensor(batch["rewards"], torch.float32).reshape(bsz)
        discounts = self._tensor(batch["discounts"], torch.float32).reshape(bsz)
        weights = batch.get("weights")
        weights = (torch.ones(bsz, device=self.device) if weights is None
                   else self._tensor(weights, torch.float32).reshape(bsz))
        rows = torch.arange(bsz, device=self.device)

        with torch.no_grad():
            self.target.reset_noise(self.noise_generator)
            # double Q: the online network picks a*, the target network evaluates it
            next_q = self.online.q_values(next_obs)
            next_mask = batch.get("next_action_mask")
            if next_mask is not None:
                m = self._tensor(next_mask, torch.bool).reshape(bsz, self.n_actions)
                m = m | ~m.any(dim=1, keepdim=True)  # no legal action (terminal): any a* works
                next_q = next_q.masked_fill(~m, -math.inf)
            next_a = next_q.argmax(dim=1)
            next_probs = self.target(next_obs, log=False)[rows, next_a]
            target = project_distribution(next_probs, rewards, discounts, self.support)

        log_p = self.online(obs, log=True)[rows, actions]  # [B, atoms]
        cross_entropy = -(target * log_p).sum(dim=-1)
        loss = (weights * cross_entropy).mean()

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.online.parameters(), self.cfg.grad_clip_norm)
        self.optimizer.step()
        self.num_updates += 1
        synced = self.num_updates % self.cfg.target_update_period == 0
        if synced:
            self.sync_target()
        self.online.reset_noise(self.noise_generator)

        with torch.no_grad():
            kl = (torch.xlogy(target, target).sum(-1) + cross_entropy.detach()).clamp_min(0.0)
            mean_q = (log_p.detach().exp() * self.support).sum(-1).mean()
        metrics = {"loss": loss.detach(), "mean_q": mean_q, "grad_norm": grad_norm.detach(),
                   "num_updates": float(self.num_updates), "target_synced": float(synced)}
        return metrics, kl

    def train_step(self, buffer, beta: float) -> dict[str, float]:
        """Sample ``cfg.batch_size`` from a PrioritizedReplayBuffer, learn, write back
        the new priorities; returns the metrics."""
        return self.train_steps(buffer, beta, 1)

    def train_steps(self, buffer, beta: float, k: int) -> dict[str, float]:
        """``k`` updates (sample, learn, write back the priorities); the last one's metrics.
        A buffer on the device (``DeviceReplayBuffer``) keeps batches and priorities there,
        so the only device sync is the metrics of the last update."""
        on_device = getattr(buffer, "on_device", False)
        metrics: dict[str, Any] = {}
        for _ in range(int(k)):
            batch = buffer.sample(self.cfg.batch_size, beta)
            metrics, kl = self._learn(batch)
            buffer.update_priorities(batch["indices"], kl if on_device else kl.cpu().numpy().astype(np.float64))
        return self._floats(metrics)

    # ----------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, metadata: Mapping[str, Any] | None = None, policy_only: bool = False,
             half: bool = False, train_state: Mapping[str, Any] | None = None) -> Path:
        """Atomically write a checkpoint (temp file in the same directory, fsync,
        os.replace). ``metadata``: plain data, e.g. the observation layout and the
        scenario name, checked again by ``load``. ``train_state``: plain data of the
        training loop (iteration, step counters, arguments) stored in the same file, so
        weights and loop state are never out of step; ``load`` puts it in
        ``agent.train_state`` (None for files without it).

        ``policy_only``: only the online network (no target, optimizer or noise state):
        enough to act and evaluate, a quarter of the size, for shipping trained
        policies; ``half`` stores its weights as float16 (loaded back as float32).
        A policy-only file cannot resume training."""
        meta = dict(metadata or {})
        _check_metadata(meta)
        if train_state is not None:
            _check_metadata(dict(train_state), "train_state")
        payload = {
            "format": CHECKPOINT_FORMAT,
            "config": self.cfg.to_dict(),
            "obs_dim": self.obs_dim,
            "n_actions": self.n_actions,
            "seed": self.seed,
            "metadata": meta,
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "num_updates": self.num_updates,
            "noise_generator": self.noise_generator.get_state(),
            "noise_generator_device": self.device.type,
        }
        if policy_only:
            online = {k: (v.half() if half and v.is_floating_point() else v) for k, v in payload["online"].items()}
            payload = {k: payload[k] for k in ("format", "config", "obs_dim", "n_actions", "seed", "metadata")}
            payload.update(online=online, policy_only=True)
        elif train_state is not None:
            payload["train_state"] = dict(train_state)
        buf = io.BytesIO()
        torch.save(payload, buf)
        path = atomic_write_bytes(path, buf.getvalue())
        return path

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        expected_obs_dim: int | None = None,
        expected_metadata: Mapping[str, Any] | None = None,
        device: str = "auto",
        expected_n_actions: int | None = None,
    ) -> "RainbowAgent":
        """Restore an agent saved by ``save`` onto ``device`` (overrides the saved
        config's device). Raises FileNotFoundError, CheckpointCorruptError (a
        ValueError) for unreadable files, CheckpointMismatchError (a ValueError) naming
        the mismatch for another obs size, action count or metadata value."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no checkpoint at {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated zip, garbage bytes, pickle errors, ...
            raise CheckpointCorruptError(
                f"{path} is not a readable RainbowAgent checkpoint (truncated or corrupt?): "
                f"{type(e).__name__}: {e}"
            ) from e
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
            raise CheckpointCorruptError(f"{path}: not a {CHECKPOINT_FORMAT} checkpoint (format {got!r})")
        policy_only = bool(payload.get("policy_only", False))
        required = _REQUIRED_KEYS if not policy_only else ("format", "config", "obs_dim", "n_actions", "metadata", "online")
        missing = [k for k in required if k not in payload]
        if missing:
            raise CheckpointCorruptError(f"{path}: checkpoint lacks {missing}")

        obs_dim, n_actions, meta = int(payload["obs_dim"]), int(payload["n_actions"]), payload["metadata"]
        if expected_obs_dim is not None and obs_dim != int(expected_obs_dim):
            raise CheckpointMismatchError(
                f"{path}: checkpoint observation size obs_dim={obs_dim} but the environment gives "
                f"obs_dim={int(expected_obs_dim)} (another observation layout or scenario; "
                f"checkpoint metadata: {meta})"
            )
        if expected_n_actions is not None and n_actions != int(expected_n_actions):
            raise CheckpointMismatchError(
                f"{path}: checkpoint n_actions={n_actions} but expected n_actions={int(expected_n_actions)}"
            )
        for key, want in dict(expected_metadata or {}).items():
            if key not in meta:
                raise CheckpointMismatchError(f"{path}: checkpoint metadata has no {key!r} (expected {want!r})")
            if meta[key] != want:
                raise CheckpointMismatchError(
                    f"{path}: checkpoint metadata {key!r} is {meta[key]!r} but expected {want!r}"
                )

        try:
            cfg = RainbowConfig.from_dict(payload["config"]).replace(device=device)
        except (TypeError, ValueError) as e:
            raise CheckpointCorruptError(f"{path}: invalid config in checkpoint: {e}") from e
        agent = cls(obs_dim, n_actions, cfg, seed=int(payload.get("seed", cfg.seed)))
        try:
            online = {k: (v.float() if v.is_floating_point() else v) for k, v in payload["online"].items()}
            agent.online.load_state_dict(online)
            if policy_only:
                agent.sync_target()
            else:
                agent.target.load_state_dict(payload["target"])
                agent.optimizer.load_state_dict(payload["optimizer"])
        except (RuntimeError, KeyError, ValueError) as e:
            raise CheckpointCorruptError(f"{path}: state dicts do not fit the network: {e}") from e
        agent.num_updates = int(payload.get("num_updates", 0))
        if payload.get("noise_generator_device") == agent.device.type and "noise_generator" in payload:
            agent.noise_generator.set_state(payload["noise_generator"])
        agent.metadata = dict(meta)
        agent.train_state = payload.get("train_state")
        return agent


__all__ = [
    "RainbowAgent",
    "resolve_device",
    "CheckpointError",
    "CheckpointMismatchError",
    "CheckpointCorruptError",
    "CHECKPOINT_FORMAT",
]
