"""Benchmark: prioritized replay sampling throughput vs naive baselines, same run.

    python -m narl_highway.agents.bench_replay [--capacities 100000 1000000] [--batch 256]

For each capacity the buffer is filled with random priorities, then timed (median of
repeats, batch of ``--batch``):

* ``PER.sample``          PrioritizedReplayBuffer.sample (stratified tree search,
                          gather of all arrays, importance weights)
* ``tree search only``    SumSegmentTree.find_prefixsum_idx for the batch
* ``PER.update_prio``     update_priorities of a batch (batched tree repair)
* baseline ``np.choice``  rng.choice(N, batch, p=P) with P recomputed from the raw
                          priorities (what a naive PER does: O(N) per batch)
* baseline ``np.choice (P cached)``  the same with P precomputed (still O(N): choice
                          builds a cumsum each call)
* baseline ``python walk`` the same tree, one Python tree walk per sample

Figures are printed as times and as ratios baseline / ours, measured side by side;
nothing here is asserted anywhere (machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from .replay import PrioritizedReplayBuffer


def _time(fn, min_time: float = 0.3, max_reps: int = 2000) -> float:
    """Median seconds per call over repeats filling ~``min_time``."""
    fn()  # warm-up
    times = []
    start = time.perf_counter()
    while (time.perf_counter() - start < min_time or len(times) < 3) and len(times) < max_reps:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _python_walk(tree, values) -> list[int]:
    """Reference scalar tree walk, one sample at a time."""
    t, cap2 = tree._tree, tree._cap2
    out = []
    for v in values:
        node = 1
        while node < cap2:
            left = 2 * node
            if v < t[left]:
                node = left
            else:
                v -= t[left]
                node = left + 1
        out.append(node - cap2)
    return out


def bench(capacity: int, obs_dim: int, batch: int, alpha: float, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    buf = PrioritizedReplayBuffer(capacity, obs_dim, alpha=alpha, seed=seed)
    chunk = 100_000
    for start in range(0, capacity, chunk):
        m = min(chunk, capacity - start)
        buf.add_batch(
            rng.normal(size=(m, obs_dim)).astype(np.float32),
            rng.integers(0, 2, m),
            rng.normal(size=m).astype(np.float32),
            rng.normal(size=(m, obs_dim)).astype(np.float32),
            np.full(m, 0.97, np.float32),
            np.zeros(m, bool),
        )
    raw = rng.exponential(1.0, capacity)
    for start in range(0, capacity, chunk):
        sl = np.arange(start, min(start + chunk, capacity))
        buf.update_priorities(sl, raw[sl])

    ours = _time(lambda: buf.sample(batch, 0.4))
    search = _time(lambda: buf._sum.find_prefixsum_idx(rng.random(batch) * buf._sum.sum()))
    upd_idx = rng.integers(0, capacity, batch)
    upd_val = rng.exponential(1.0, batch)
    update = _time(lambda: buf.update_priorities(upd_idx, upd_val))

    def naive():
        p = (raw + buf.eps) ** alpha
        p /= p.sum()
        return rng.choice(capacity, batch, p=p)

    p_cached = (raw + buf.eps) ** alpha
    p_cached /= p_cached.sum()
    choice = _time(naive, min_time=0.5, max_reps=200)
    choice_cached = _time(lambda: rng.choice(capacity, batch, p=p_cached), min_time=0.5, max_reps=200)
    walk = _time(lambda: _python_walk(buf._sum, rng.random(batch) * buf._sum.sum()), min_time=0.5, max_reps=200)
    return {
        "PER.sample": ours,
        "tree search only": search,
        "PER.update_prio": update,
        "np.choice": choice,
        "np.choice (P cached)": choice_cached,
        "python walk": walk,
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capacities", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--obs-dim", type=int, default=16)
    ap.add_argument("--alpha", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    for cap in args.capacities:
        r = bench(cap, args.obs_dim, args.batch, args.alpha, args.seed)
        print(f"\ncapacity {cap:,}  batch {args.batch}  obs_dim {args.obs_dim}")
        print(f"  {'':28s} {'ms/batch':>10s} {'samples/s':>12s}")
        for name, t in r.items():
            print(f"  {name:28s} {t * 1e3:10.3f} {args.batch / t:12,.0f}")
        ours, search = r["PER.sample"], r["tree search only"]
        print("  ratios (baseline time / ours):")
        for base in ("np.choice", "np.choice (P cached)"):
            print(f"    {base:26s} / PER.sample        = {r[base] / ours:8.1f}x")
        print(f"    {'python walk':26s} / tree search only = {r['python walk'] / search:8.1f}x")


if __name__ == "__main__":
    main()
