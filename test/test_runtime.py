"""The process-wide BLAS limit of the hot path (biomech_ekf/runtime.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

CHECK = """
from biomech_ekf.runtime import limit_blas_threads
limit_blas_threads()  # first thing: before the filter's modules import scipy
import biomech_ekf.estimation.ekf  # noqa: E402,F401
import json
from threadpoolctl import threadpool_info
print(json.dumps([i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]))
"""


def test_one_blas_thread_for_numpy_and_scipy_whatever_is_imported_first() -> None:
    """Called before scipy was loaded, the limit used to hold numpy's OpenBLAS alone, for good:
    scipy's ran two threads and the full body's 13-IMU update took 7.8 ms instead of 1.06. In a
    fresh process (the test session's own limit does not apply there), every BLAS is at one."""
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    result = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, env=env, check=True)
    threads = json.loads(result.stdout.strip().splitlines()[-1])
    assert len(threads) >= 2, f"expected numpy's and scipy's OpenBLAS, found {threads}"
    assert threads == [1] * len(threads)
