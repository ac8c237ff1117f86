"""One BLAS thread per run: the same bits on every executor and machine.

OpenBLAS splits its work differently for another thread count, and the
analytic engine's implicit solver (LU factorisations) then differs in the last
bits; one thread is the only count that is the same everywhere. Every run of
the pipeline (:func:`spa_mj.run.pipeline.evaluate`) holds it, whoever calls it
(the command line, a study's executor, the pytest plugin, a user's script).
"""

from __future__ import annotations

__all__ = ["one_blas_thread"]


def one_blas_thread():
    """Context manager: the BLAS/LAPACK libraries on one thread inside (restored after).

    threadpoolctl limits the libraries loaded when it is called, so NumPy's and
    SciPy's (each wheel brings its own OpenBLAS) are loaded first.
    """
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")
