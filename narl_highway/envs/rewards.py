"""The NARL reward (docs/semantics.md), per RV decision, vectorized.

``R = R_local + R_conflict + alpha * R_neighbor`` with, for an RV deciding ``a``:

- ``R_local = +w_d`` on Go, ``-w_d`` on Stop, where ``w_d`` is the normalized average
  waiting of the RV's own direction at the moment of the decision (the ``w`` entry of the
  first direction of its observation: mean zone waiting / ``observation.wait_scale``,
  clipped to [0, 1]);
- ``R_conflict = -conflict_penalty`` (default 1) when the RV, after this decision, enters
  its junction and the engine flags that entry as a conflict (a vehicle on a foe link is
  inside the junction and has not cleared the crossing point). It is charged to the
  RV's *last* decision before the entry, which is a Go, or a Stop the RV could no longer
  obey (a forced commit: the transition records ``forced``). Else 0;
- ``R_neighbor = max(0, p_target - p_current)`` on Go, 0 on Stop. ``p_current`` is the RV
  share among the vehicles in the control zones of the *downstream* controlled
  intersection on the RV's route (the crossing after its current one) at the moment of
  the decision. When the route crosses no further controlled intersection,
  ``R_neighbor = 0``; when the downstream zones are empty, ``p_current = p_empty``
  (config ``reward.p_empty``; default None = ``p_target``, i.e. ``R_neighbor = 0``:
  there is nothing to balance). ``p_target`` defaults to the configured RV rate.

``alpha`` defaults to 1 for NARL observations and 0 for LocalRL (the single-intersection
baseline of Wang et al. has no neighbor term).

``reward.local_waiting`` (default ``'own'``, the paper's ``R_local`` above). ``'net'``:
a Go earns ``w_own - w_other`` instead of ``w_own``, where ``w_other`` is the largest
normalized waiting among the *other* directions of the RV's intersection (the vehicles
a Go keeps waiting); a Stop still costs ``-w_own``. Not the paper's: with ``'own'`` an
RV on a priority road, whose direction does not wait (``w_own = 0``), gains nothing by
giving a starved minor road a gap, so a learner has no reason to; ``'net'`` pays for
that (Go iff ``2 w_own > w_other`` for a myopic agent) and, unlike ``+-(w_own - w_other)``,
has no all-Stop fixed point (when every direction waits alike a Go still beats a Stop).
See ``tests/test_smoke_training.py`` for what each learns on a congested grid.

:class:`NarlReward` holds these settings: its components come back by name
(:data:`COMPONENTS`), and :meth:`NarlReward.total` weights them by config (``R_local`` and
``R_conflict`` 1, ``R_neighbor`` ``alpha``; the conflict penalty is in ``R_conflict``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..semantics import GO

#: the reward components, by name, in the order they are summed
COMPONENTS = ("R_local", "R_conflict", "R_neighbor")


def decision_components(action: np.ndarray, w_own: np.ndarray, p_down: np.ndarray, has_down: np.ndarray,
                        p_target: float, p_empty: float | None = None,
                        w_go_cost: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(R_local, R_neighbor) of decisions, known at decision time. R_neighbor is unweighted.

    ``w_go_cost`` (``local_waiting='net'``): subtracted from the Go reward only."""
    action = np.asarray(action)
    w_own = np.asarray(w_own, np.float64)
    go = action == GO
    w_go = w_own if w_go_cost is None else w_own - np.asarray(w_go_cost, np.float64)
    r_local = np.where(go, w_go, -w_own)
    p = np.asarray(p_down, np.float64)
    fill = p_target if p_empty is None else p_empty
    p = np.where(np.isfinite(p), p, fill)
    r_neighbor = np.where(go & np.asarray(has_down, bool), np.maximum(0.0, p_target - p), 0.0)
    return r_local, r_neighbor


def conflict_component(conflict: np.ndarray, penalty: float = 1.0) -> np.ndarray:
    """R_conflict of decisions whose junction entry was (True) or was not a conflict."""
    return np.where(np.asarray(conflict, bool), -float(penalty), 0.0)


def total_reward(r_local, r_conflict, r_neighbor, alpha: float) -> np.ndarray:
    return np.asarray(r_local) + np.asarray(r_conflict) + alpha * np.asarray(r_neighbor)


@dataclass(frozen=True)
class NarlReward:
    """The reward settings of one env (config ``reward``; see the module doc)."""

    weights: Mapping[str, float]  # component name -> weight
    p_target: float
    p_empty: float | None = None
    conflict_penalty: float = 1.0
    local_waiting: str = "own"

    @classmethod
    def from_config(cls, reward: Mapping, rv_rate: float, default_alpha: float) -> "NarlReward":
        """From config ``reward``; ``alpha`` None is ``default_alpha`` (the observation type's)."""
        alpha = float(reward["alpha"]) if reward["alpha"] is not None else float(default_alpha)
        p_target = float(reward["p_target"]) if reward["p_target"] is not None else float(rv_rate)
        return cls({"R_local": 1.0, "R_conflict": 1.0, "R_neighbor": alpha}, p_target, reward["p_empty"],
                   float(reward["conflict_penalty"]), reward["local_waiting"])

    @property
    def alpha(self) -> float:
        return self.weights["R_neighbor"]

    def decision(self, actions: np.ndarray, rows: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``R_local`` and ``R_neighbor`` (unweighted) of decisions on observation rows
        (:meth:`ObservationBuilder.observe`), known at decision time."""
        cost = rows["w_other_max"] if self.local_waiting == "net" else None
        r_local, r_neighbor = decision_components(actions, rows["w_own"], rows["p_down"], rows["down_intersection"] >= 0,
                                                  self.p_target, self.p_empty, w_go_cost=cost)
        return {"R_local": r_local, "R_neighbor": r_neighbor}

    def entry(self, conflict: np.ndarray) -> dict[str, np.ndarray]:
        """``R_conflict`` of decisions whose junction entry was (True) or was not a conflict."""
        return {"R_conflict": conflict_component(conflict, self.conflict_penalty)}

    def total(self, components: Mapping[str, np.ndarray]) -> np.ndarray:
        """The weighted sum of the :data:`COMPONENTS`, in that order."""
        out = None
        for name in COMPONENTS:
            term = self.weights[name] * np.asarray(components[name])
            out = term if out is None else out + term
        return out
