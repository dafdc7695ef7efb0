"""Bare numba, nothing of swarm: the CPU and memory a process spends to import numba and call one cached njit
function (a script, not a test). Run it twice: the first run compiles and caches the function.

    python benchmarks/numba_start.py
"""

import resource
import time

t0 = time.process_time()
import numpy as np  # noqa: E402

t1 = time.process_time()
from numba import njit  # noqa: E402

t2 = time.process_time()


@njit(cache=True)
def step(x):
    total = 0.0
    for i in range(x.shape[0]):
        total += x[i] * x[i]
    return total


step(np.ones(4))
t3 = time.process_time()
r = resource.getrusage(resource.RUSAGE_SELF)
cpu = f"numpy {t1 - t0:.2f} s, import numba {t2 - t1:.2f} s, first call (cached) {t3 - t2:.2f} s"
print(f"{cpu}, RSS {r.ru_maxrss / 1024:.0f} MB")
