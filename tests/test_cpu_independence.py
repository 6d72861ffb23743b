"""Same seed, same result on every CPU: the light engine's figures do not depend on which
SIMD instructions numpy dispatches to.

numpy picks a ufunc's inner loop by the CPU's features at import; on AVX-512 some of
them (``np.power`` among them) are vector routines whose last bit differs from the C
library's, and car following turns one last bit into another run. The engine's
arithmetic must therefore stay off those loops. The test runs the same episodes in two
fresh processes, one with every AVX-512 loop numpy has and one with them switched off
(``NPY_DISABLE_CPU_FEATURES``), and asks for identical figures. On a CPU without AVX-512
there is nothing to switch off and the test is skipped, saying so."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from narl_highway.engine.idm import power

RUNS = """
import hashlib, json
import numpy as np
from narl_highway.controllers import run_episode
from narl_highway.engine.idm import idm_acceleration, steady_state_gap

rng = np.random.default_rng(0)
n = 200_000
v, v0 = rng.uniform(0, 20, n), rng.uniform(5, 20, n)
gap, dv = rng.uniform(0.5, 100, n), rng.uniform(-5, 5, n)
acc = idm_acceleration(v, v0, gap, dv, 2.6, 4.5, 1.0, 4.0, 2.5)
eq = steady_state_gap(rng.uniform(0, 0.99, n) * v0, v0, 1.0, 4.0, 2.5)
digest = hashlib.sha256(acc.tobytes() + eq.tobytes()).hexdigest()
# a run where one last bit of the power once made another run (Colorado, seed 0)
m = run_episode("colorado_springs", "hv_signalized", seed=0, duration=1500.0, measure_start=500.0).metrics
print(json.dumps([digest, m["mean_waiting"], m["passages"], m["insertion_queue"]]))
"""

def _avx512_features() -> list[str]:
    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__
    return [f for f, on in __cpu_features__.items() if on and (f.startswith("AVX512") or f == "X86_V4")]


def _figures(env: dict) -> list:
    r = subprocess.run([sys.executable, "-c", RUNS], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_power_is_the_c_librarys_pow():
    x = np.linspace(0.0, 1.3, 1001)
    import math

    assert [float(v) for v in power(x, 4.0)] == [math.pow(float(v), 4.0) for v in x]
    assert power(np.array([0.5]), np.array([4.0]))[0] == 0.0625


def test_figures_are_the_same_with_and_without_avx512():
    avx512 = _avx512_features()
    if not avx512:
        pytest.skip("this CPU has no AVX-512: numpy dispatches to nothing that could differ")
    env = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES")}
    without = {**env, "NPY_DISABLE_CPU_FEATURES": " ".join(avx512)}
    assert _figures(env) == _figures(without)
