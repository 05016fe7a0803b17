"""Process-wide settings for the hot path."""

from __future__ import annotations

import numpy  # noqa: F401  (its bundled OpenBLAS, loaded before the limit below)
import scipy.linalg  # noqa: F401  (the filter's LAPACK calls: scipy's own bundled OpenBLAS)
from threadpoolctl import threadpool_info, threadpool_limits

_limited_libraries = 0


def limit_blas_threads() -> None:
    """One BLAS thread for numpy's and scipy's OpenBLAS alike.

    The filter's matrices are ~100×100: with two threads each, numpy's and scipy's bundled
    OpenBLAS contend for two cores and a Cholesky-based update ran 30× slower than with one (a
    13-IMU update 7.8 ms instead of 1 ms). threadpoolctl only limits libraries already loaded:
    this module loads both, and a BLAS loaded later is limited at the next call (every Pipeline
    makes one)."""
    global _limited_libraries
    loaded = sum(1 for library in threadpool_info() if library.get("user_api") == "blas")
    if loaded > _limited_libraries:
        threadpool_limits(limits=1, user_api="blas")
        _limited_libraries = loaded
