"""Process-wide settings for the hot path."""

from __future__ import annotations

from threadpoolctl import threadpool_limits

_limited = False


def limit_blas_threads() -> None:
    """One BLAS thread for numpy's and scipy's OpenBLAS alike (call after both are imported).

    The filter's matrices are ~100×100: with two threads each, numpy's and scipy's bundled
    OpenBLAS contend for two cores and a Cholesky-based update ran 30× slower than with one.
    threadpoolctl only limits libraries already loaded, so this runs when the pipeline is built.
    """
    global _limited
    if not _limited:
        threadpool_limits(limits=1, user_api="blas")
        _limited = True
