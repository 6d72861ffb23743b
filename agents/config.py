"""Hyper-parameters of the Rainbow DQN shared by every RV.

One dataclass, one comment per field. The values the paper gives (three hidden layers
of 512, learning rate 5e-4, gamma 0.99, 1,000 training iterations) are the defaults;
the rest are the choices of Hessel et al. (2018, "Rainbow") scaled to this problem,
documented where they differ.

Units: "transitions" are single (RV decision -> next decision) samples stored in the
replay buffer; "env steps" are calls of the batched environment's ``step`` (one call
asks every RV in a control zone for a decision, so it yields many transitions);
"updates" are gradient steps of the learner.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping


@dataclass
class RainbowConfig:
    # --- network -------------------------------------------------------------------
    hidden_sizes: tuple[int, ...] = (512, 512, 512)
    """Widths of the hidden layers (paper: three of 512). All but the last form the
    plain-linear trunk; the last is the width of the hidden *noisy* layer of each
    dueling stream, so every input-to-output path has ``len(hidden_sizes)`` hidden
    layers."""

    num_atoms: int = 51
    """Number of atoms of the C51 return distribution (Bellemare et al. 2017)."""

    v_min: float = -10.0
    """Lowest atom of the return support. Per-decision rewards are bounded by about
    |R_local| <= 1 (normalized waiting), R_conflict in {-1, 0}, alpha*R_neighbor in
    [0, alpha], and an RV's episode (one approach to one intersection) lasts a few to
    a few tens of decisions, so discounted returns fall well inside [-10, 10]; returns
    outside are clipped onto the end atoms by the projection."""

    v_max: float = 10.0
    """Highest atom of the return support (see ``v_min``)."""

    noisy_sigma0: float = 0.5
    """Initial noise scale of factorized NoisyLinear layers: sigma is initialized to
    sigma0 / sqrt(fan_in) (Fortunato et al. 2018)."""

    # --- optimisation ----------------------------------------------------------------
    lr: float = 5e-4
    """Adam learning rate (paper: 5e-4)."""

    adam_eps: float = 1.5e-4
    """Adam epsilon (Rainbow uses 1.5e-4 with lr 6.25e-5; kept, it only matters for
    near-zero second moments)."""

    grad_clip_norm: float = 10.0
    """Global L2 norm the gradients are clipped to before each Adam step (Rainbow: 10).
    Set to ``math.inf`` to disable clipping (the norm is still reported)."""

    gamma: float = 0.99
    """Per-decision discount factor (paper: 0.99)."""

    n_step: int = 3
    """Multi-step return length n (Rainbow: 3). Windows shorter than n occur only at an
    RV's termination (it enters the junction) or when it vanishes (truncation)."""

    batch_size: int = 256
    """Transitions per gradient update."""

    target_update_period: int = 2000
    """Gradient *updates* between hard copies of the online network into the target
    network."""

    train_frequency: int = 1
    """Env steps between gradient updates (one batched env step yields many
    transitions, so 1 is a reasonable replay ratio)."""

    replay_ratio: float | None = 4.0
    """Gradient samples learned per stored transition: ``stored * replay_ratio /
    batch_size`` updates are due after each decision step, whatever the number of
    transitions a step yields. The default is the ratio the trainer before it had on
    Colorado: one update of 256 per decision step at 66 transitions per decision step
    (measured over a 1,500 s episode, untrained and trained policy alike), 256 / 66 = 3.9.
    None: that trainer, one update every ``train_frequency`` decision steps (a ratio of
    batch_size / transitions per step: 3.9 on Colorado but 67 on grid-2x2, 3.8 per step)."""

    learning_starts: int = 5000
    """Transitions stored in the replay buffer before the first gradient update."""

    # --- prioritized replay ------------------------------------------------------------
    buffer_capacity: int = 1_000_000
    """Replay capacity in transitions (Rainbow: 1e6). At obs_dim ~ 30 this is about
    250 MB of preallocated float32 storage."""

    per_alpha: float = 0.5
    """Priority exponent: P(i) ~ p_i ** alpha (Rainbow: 0.5; 0 = uniform replay)."""

    per_beta0: float = 0.4
    """Initial importance-sampling exponent; annealed linearly to ``per_beta_final``
    over the whole training run (Rainbow: 0.4 -> 1)."""

    per_beta_final: float = 1.0
    """Importance-sampling exponent reached at the end of training (full correction)."""

    per_eps: float = 1e-6
    """Added to every priority before the exponent, so no transition gets probability
    zero."""

    # --- training run ------------------------------------------------------------------
    iterations: int = 1000
    """Training iterations (paper: 1,000). One iteration is one chunk of
    ``env_steps_per_iteration`` batched env steps (a chunk of an environment episode;
    the environment is reset whenever its episode ends, also mid-iteration), followed
    by the gradient updates due in that chunk. PER beta is annealed over
    ``iterations * env_steps_per_iteration`` env steps."""

    env_steps_per_iteration: int = 100
    """Env steps per training iteration (provisional definition, see ``iterations``)."""

    # --- runtime -----------------------------------------------------------------------
    device: str = "auto"
    """Torch device: "auto" (CUDA if available, else CPU), "cpu", "cuda" or "cuda:N".
    Asking for CUDA without a GPU is an error, never a silent fallback."""

    seed: int = 0
    """Seed of network initialization, noise and replay sampling."""

    def __post_init__(self) -> None:
        if isinstance(self.hidden_sizes, list):
            self.hidden_sizes = tuple(self.hidden_sizes)
        self.validate()

    # ---------------------------------------------------------------------------------
    def validate(self) -> "RainbowConfig":
        """Check every field; raise ``ValueError`` naming the offending field."""

        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"RainbowConfig.{name}={getattr(self, name)!r}: {why}")

        def is_int(v: Any) -> bool:
            return isinstance(v, int) and not isinstance(v, bool)

        def is_num(v: Any) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isnan(v)

        hs = self.hidden_sizes
        if not isinstance(hs, tuple) or len(hs) == 0 or not all(is_int(h) and h > 0 for h in hs):
            raise bad("hidden_sizes", "must be a non-empty sequence of positive ints")
        for name in ("num_atoms",):
            if not is_int(getattr(self, name)) or getattr(self, name) < 2:
                raise bad(name, "must be an int >= 2")
        for name in ("v_min", "v_max", "lr", "adam_eps", "gamma", "noisy_sigma0",
                     "per_alpha", "per_beta0", "per_beta_final", "per_eps", "grad_clip_norm"):
            if not is_num(getattr(self, name)):
                raise bad(name, "must be a number")
        if not (math.isfinite(self.v_min) and math.isfinite(self.v_max)):
            raise bad("v_min", "support bounds must be finite")
        if not self.v_min < self.v_max:
            raise bad("v_max", f"must be > v_min={self.v_min}")
        for name in ("lr", "adam_eps", "grad_clip_norm"):
            if not getattr(self, name) > 0:
                raise bad(name, "must be > 0")
        if not 0.0 <= self.gamma <= 1.0:
            raise bad("gamma", "must be in [0, 1]")
        if not self.noisy_sigma0 >= 0:
            raise bad("noisy_sigma0", "must be >= 0")
        if not self.per_alpha >= 0:
            raise bad("per_alpha", "must be >= 0")
        for name in ("per_beta0", "per_beta_final"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(name, "must be in [0, 1]")
        if not self.per_eps > 0:
            raise bad("per_eps", "must be > 0")
        for name in ("n_step", "batch_size", "target_update_period", "train_frequency",
                     "buffer_capacity", "iterations", "env_steps_per_iteration"):
            if not is_int(getattr(self, name)) or getattr(self, name) < 1:
                raise bad(name, "must be an int >= 1")
        rr = self.replay_ratio
        if rr is not None and not (is_num(rr) and math.isfinite(rr) and rr > 0):
            raise bad("replay_ratio", "must be a finite number > 0, or None (one update per train_frequency steps)")
        if not is_int(self.learning_starts) or self.learning_starts < 0:
            raise bad("learning_starts", "must be an int >= 0")
        if self.batch_size > self.buffer_capacity:
            raise bad("batch_size", f"must be <= buffer_capacity={self.buffer_capacity}")
        if not is_int(self.seed):
            raise bad("seed", "must be an int")
        dev = self.device
        if not isinstance(dev, str) or not (
            dev in ("auto", "cpu", "cuda") or (dev.startswith("cuda:") and dev[5:].isdigit())
        ):
            raise bad("device", 'must be "auto", "cpu", "cuda" or "cuda:N"')
        return self

    # ---------------------------------------------------------------------------------
    @property
    def total_env_steps(self) -> int:
        """Env steps of the whole training run (the PER beta annealing horizon)."""
        return self.iterations * self.env_steps_per_iteration

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples kept) for checkpoints and logs."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RainbowConfig":
        """Inverse of ``to_dict``; unknown keys are an error (ValueError naming them)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"RainbowConfig: unknown field(s) {unknown}")
        return cls(**dict(d))

    def replace(self, **changes: Any) -> "RainbowConfig":
        """Copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


__all__ = ["RainbowConfig"]
