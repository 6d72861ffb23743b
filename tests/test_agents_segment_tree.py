import numpy as np
import pytest

from narl_highway.agents.segment_tree import MinSegmentTree, SumSegmentTree


@pytest.mark.parametrize("capacity", [1, 2, 7, 1000, 1024])
def test_prefixsum_search_matches_cumsum_searchsorted(capacity):
    rng = np.random.default_rng(capacity)
    tree = SumSegmentTree(capacity)
    # integer priorities: every partial sum is exact in float64, so tree and cumsum agree
    pr = rng.integers(0, 10, capacity).astype(np.float64)
    pr[0] = max(pr[0], 1.0)
    tree[np.arange(capacity)] = pr
    cs = np.cumsum(pr)
    assert tree.sum() == cs[-1]
    v = rng.random(5000) * cs[-1]
    v = np.concatenate([v, cs[:-1][pr[1:] > 0], [0.0]])  # exact boundaries too
    got = tree.find_prefixsum_idx(v)
    ref = np.searchsorted(cs, v, side="right")
    np.testing.assert_array_equal(got, ref)
    assert np.all(pr[got] > 0)  # zero-priority leaves are never returned


def test_out_of_range_queries_are_clipped():
    tree = SumSegmentTree(5)
    tree[np.arange(3)] = [1.0, 2.0, 3.0]
    assert tree.find_prefixsum_idx(np.array([-1.0]))[0] == 0
    assert tree.find_prefixsum_idx(np.array([6.0, 100.0])).tolist() == [2, 2]
    assert tree.find_prefixsum_idx(2.5) == 1  # scalar in, scalar out


def test_batched_updates_duplicates_and_min():
    rng = np.random.default_rng(0)
    cap = 300
    s, m = SumSegmentTree(cap), MinSegmentTree(cap)
    ref = np.zeros(cap)
    ref_min = np.full(cap, np.inf)
    assert m.min() == np.inf
    for _ in range(50):
        idx = rng.integers(0, cap, 64)
        val = rng.random(64)
        s[idx] = val
        m[idx] = val
        # reference: the last occurrence of a duplicated index wins
        for i, x in zip(idx, val):
            ref[i] = x
            ref_min[i] = x
        np.testing.assert_allclose(s.sum(), ref.sum(), rtol=1e-12)
        assert m.min() == ref_min.min()
        np.testing.assert_array_equal(s[np.arange(cap)], ref)
    # every internal node is the reduction of its children
    t = s._tree
    c2 = s._cap2
    np.testing.assert_allclose(t[1:c2], t[2 : 2 * c2 : 2] + t[3 : 2 * c2 : 2], rtol=1e-12)
    # broadcast scalar value
    m[np.array([3, 4])] = -1.0
    assert m.min() == -1.0
    assert s[5] == ref[5]


def test_index_errors():
    s = SumSegmentTree(4)
    with pytest.raises(IndexError):
        s[np.array([4])] = 1.0
    with pytest.raises(ValueError):
        SumSegmentTree(0)
