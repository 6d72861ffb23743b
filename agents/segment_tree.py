"""Sum and min segment trees over numpy arrays, with vectorized batch operations.

The tree is the usual implicit binary heap: node 1 is the root, node i has children
2i and 2i+1, and the ``capacity`` leaves (rounded up to a power of two) sit at
``[cap2, 2*cap2)``. Every batch operation loops over the tree *depth* only
(log2(capacity) iterations of numpy work on whole index arrays), never over the batch:

* ``tree[indices] = values`` sets many leaves, then recomputes the affected parents
  level by level (one vectorized reduction per level).
* ``SumSegmentTree.find_prefixsum_idx(prefix_sums)`` walks all queries down the tree
  together.

Values are stored as float64 so sums of up to millions of priorities stay accurate.
"""

from __future__ import annotations

import numpy as np


class SegmentTree:
    """Base class: a complete binary tree reduced with ``op`` (``neutral`` fills unused
    leaves)."""

    def __init__(self, capacity: int, op: np.ufunc, neutral: float) -> None:
        if int(capacity) < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._cap2 = 1 << max(0, (self.capacity - 1).bit_length())  # power of two >= capacity
        self._depth = self._cap2.bit_length() - 1  # number of levels below the root
        self._op = op
        self._neutral = float(neutral)
        self._tree = np.full(2 * self._cap2, self._neutral, dtype=np.float64)

    # --- leaves ------------------------------------------------------------------------
    def _check(self, idx: np.ndarray) -> np.ndarray:
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self.capacity):
            raise IndexError(f"leaf index out of range [0, {self.capacity})")
        return idx

    def __getitem__(self, indices) -> np.ndarray | float:
        idx = self._check(indices)
        out = self._tree[idx + self._cap2]
        return float(out) if out.ndim == 0 else out

    def __setitem__(self, indices, values) -> None:
        self.update(indices, values)

    def update(self, indices, values) -> None:
        """Set leaves ``indices`` to ``values`` (broadcast) and repair their ancestors.

        If an index occurs several times, its last value wins (deterministically)."""
        idx = self._check(np.atleast_1d(indices)).ravel()
        vals = np.broadcast_to(np.asarray(values, dtype=np.float64), idx.shape)
        if idx.size == 0:
            return
        # keep the last occurrence of duplicated indices
        rev_unique, rev_pos = np.unique(idx[::-1], return_index=True)
        idx = rev_unique
        vals = vals[::-1][rev_pos]
        nodes = idx + self._cap2
        self._tree[nodes] = vals
        for _ in range(self._depth):
            # siblings share a parent: duplicates here only rewrite the same value
            nodes = nodes >> 1
            self._tree[nodes] = self._op(self._tree[2 * nodes], self._tree[2 * nodes + 1])

    def reduce_all(self) -> float:
        """Reduction over all leaves (the root), O(1)."""
        return float(self._tree[1])

    @property
    def leaves(self) -> np.ndarray:
        """Read-only view of the ``capacity`` leaf values."""
        v = self._tree[self._cap2 : self._cap2 + self.capacity]
        v = v.view()
        v.flags.writeable = False
        return v


class SumSegmentTree(SegmentTree):
    def __init__(self, capacity: int) -> None:
        super().__init__(capacity, np.add, 0.0)

    def sum(self) -> float:
        """Sum of all leaves."""
        return self.reduce_all()

    def find_prefixsum_idx(self, prefix_sums) -> np.ndarray:
        """For each query v, the smallest leaf index i with ``sum(leaves[:i+1]) > v``.

        Equivalent to ``np.searchsorted(np.cumsum(leaves), v, side="right")``, i.e. the
        leaf whose cumulative interval ``[cumsum[i-1], cumsum[i])`` contains v; leaves of
        value 0 are never returned for v in ``[0, sum())``. Queries outside that range are
        clipped to it; results are clipped to ``[0, capacity)``. Vectorized: one numpy
        step per tree level for the whole batch."""
        v = np.array(prefix_sums, dtype=np.float64, copy=True)
        scalar = v.ndim == 0
        v = np.atleast_1d(v)
        total = self._tree[1]
        v = np.clip(v, 0.0, np.nextafter(total, 0.0) if total > 0 else 0.0)
        nodes = np.ones(v.shape, dtype=np.int64)
        for _ in range(self._depth):
            left = 2 * nodes
            left_sum = self._tree[left]
            go_right = v >= left_sum
            v = np.where(go_right, v - left_sum, v)
            nodes = np.where(go_right, left + 1, left)
        out = np.minimum(nodes - self._cap2, self.capacity - 1)
        return out[0] if scalar else out


class MinSegmentTree(SegmentTree):
    def __init__(self, capacity: int) -> None:
        super().__init__(capacity, np.minimum, np.inf)

    def min(self) -> float:
        """Minimum over all leaves (+inf while empty)."""
        return self.reduce_all()


__all__ = ["SegmentTree", "SumSegmentTree", "MinSegmentTree"]
