"""VectorNStep, keyed by (env_index, rv_id), equals the single trainer's NStepAccumulator per copy."""
import numpy as np
import pytest

from narl_highway.agents.nstep import NStepAccumulator
from narl_highway.agents.nstep_vector import VectorNStep

F = 3


def _steps(rng, num_envs, n_steps, n_rvs=12):
    """Random vector steps: each a sorted set of (env, rv) rows with a transition each."""
    for _ in range(n_steps):
        keys = sorted({(int(e), int(r)) for e, r in zip(rng.integers(0, num_envs, 10), rng.integers(0, n_rvs, 10))})
        m = len(keys)
        env, rv = (np.asarray(x, np.int64) for x in zip(*keys))
        yield (env, rv, rng.normal(size=(m, F)).astype(np.float32), rng.integers(0, 2, m),
               rng.normal(size=m).astype(np.float32), rng.normal(size=(m, F)).astype(np.float32), rng.random(m) < 0.3)


def _fields(b):
    return [np.asarray(x) for x in (b.obs, b.actions, b.rewards, b.next_obs, b.discounts, b.dones, b.n_steps)]


def _assert_same(a, b):
    for x, y in zip(_fields(a), _fields(b)):
        np.testing.assert_array_equal(x, y)  # to the bit


@pytest.mark.parametrize("n_step", [1, 3, 5])
def test_one_copy_equals_the_accumulator_in_order_and_to_the_bit(n_step):
    rng = np.random.default_rng(n_step)
    vec, acc = VectorNStep(n_step, 0.99, F, 1), NStepAccumulator(n_step, 0.99, F)
    for env, rv, o, a, r, no, t in _steps(rng, 1, 60):
        _assert_same(vec.add(env, rv, o, a, r, no, t), acc.add(rv.tolist(), o, a, r, no, t))
        assert len(vec) == len(acc)
    _assert_same(vec.drop_all(), acc.drop_all())
    assert len(vec) == 0


def test_copies_are_keyed_apart_and_equal_the_per_copy_accumulators():
    rng = np.random.default_rng(7)
    b = 4
    vec = VectorNStep(3, 0.9, F, b)
    accs = [NStepAccumulator(3, 0.9, F) for _ in range(b)]
    for step in _steps(rng, b, 80):
        env, rv, o, a, r, no, t = step
        out = vec.add(*step)
        got_env = np.asarray([k[0] for k in out.agent_ids], np.int64)
        for i in range(b):
            m = env == i
            want = accs[i].add(rv[m].tolist(), o[m], a[m], r[m], no[m], t[m])
            _assert_same(TransitionView(out, got_env == i), want)  # same rows, same order within the copy
    assert len(vec) == sum(len(acc) for acc in accs) > 0
    out = vec.drop_all()
    got_env = np.asarray([k[0] for k in out.agent_ids], np.int64)
    for i in range(b):
        _assert_same(TransitionView(out, got_env == i), accs[i].drop_all())
    assert len(vec) == 0 and vec.clear() == 0


class TransitionView:
    """The rows of a TransitionBatch where mask holds."""

    def __init__(self, b, mask):
        for name in ("obs", "actions", "rewards", "next_obs", "discounts", "dones", "n_steps"):
            setattr(self, name, np.asarray(getattr(b, name))[mask])


def test_clear_forgets_and_rv_ids_beyond_the_table_grow_it():
    vec = VectorNStep(3, 0.99, F, 2)
    z = np.zeros((1, F), np.float32)
    vec.add([1], [10_000], z, [1], [0.5], z, [False])
    assert len(vec) == 1
    assert vec.clear() == 1 and len(vec) == 0
    assert len(vec.drop_all()) == 0
