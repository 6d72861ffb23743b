"""The Intelligent Driver Model (Treiber et al. 2000), the same law SUMO's
``carFollowModel="IDM"`` implements: written once (``_idm``) and compiled twice, as a
scalar function for the step's kernels and as a ufunc over arrays. Pure functions."""
from __future__ import annotations

import math

import numpy as np
from numba import njit, vectorize


@vectorize(["float64(float64, float64)"], cache=True)
def power(x, y):
    """``x ** y`` by the C library's ``pow``, bit for bit the same on every CPU.

    ``np.power`` dispatches on the CPU's SIMD features: on AVX-512 it runs a vector
    routine whose last bit differs from ``pow``'s, and car following turns one last bit
    into another run (Colorado's HV-Signalized waiting, seed 0: 21.50 s on AVX-512 and
    21.22 s without). Compiled, ``**`` is a call to ``pow`` whatever the CPU."""
    return x ** y


def _idm(v, v0, gap, dv, accel, decel, tau, delta, min_gap):
    """IDM acceleration of one vehicle (the law; compiled below as a scalar function for
    the kernels and as a ufunc for arrays, so both give the same bits).

    v: own speed (m/s); v0: desired speed; gap: net distance to the leader's rear (m,
    bumper to bumper, inf when free); dv: v - v_leader; accel/decel: a, b; tau: T;
    min_gap: s0.
    """
    s_star = min_gap + max(0.0, v * tau + v * dv / (2.0 * math.sqrt(accel * decel)))
    free = 1.0 - (max(v, 0.0) / max(v0, 1e-6)) ** delta
    gap = max(gap, 1e-3)
    interaction = (s_star / gap) ** 2  # 0 on a free road (gap inf), as exactly as a branch would give
    return accel * (free - interaction)


idm_scalar = njit(cache=True)(_idm)
idm_acceleration = vectorize(["float64(float64, float64, float64, float64, float64, float64, float64, float64, float64)"],
                             cache=True)(_idm)
"""IDM acceleration over arrays (broadcasting as a ufunc); see ``_idm``."""


def steady_state_gap(v, v0, tau, delta, min_gap):
    """Equilibrium gap of IDM at speed v (acceleration zero behind a leader at speed v)."""
    return (min_gap + v * tau) / np.sqrt(1.0 - power(v / v0, delta))


def csr_expand(ptr: np.ndarray, owners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each owner o (index into ptr's rows), all rows ptr[o]:ptr[o+1].

    Returns (position in ``owners`` of each row, row index), without a Python loop.
    """
    start = ptr[owners]
    count = ptr[owners + 1] - start
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pos = np.repeat(np.arange(len(owners)), count)
    first = np.cumsum(count) - count
    rows = start[pos] + (np.arange(total) - first[pos])
    return pos, rows
