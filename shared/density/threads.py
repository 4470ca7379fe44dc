"""Thread caps for the BLAS and OpenMP pools the density core runs on.

numpy's OpenBLAS and faiss's OpenMP/OpenBLAS each start one thread per core. On a small board that
also runs the embedder they oversubscribe the cores and spin against each other: on the busy
2-core dev machine a PCA calibration of 2,000 × 2048 took 13.2 s with the default pools and 0.61 s
with one thread each (docs/bench-density.md, "Thread pools"). One decision is a single-query
scan that gains nothing from a second thread, so the density service should call
:func:`limit_threads` once at start-up.
"""

from __future__ import annotations

import faiss

__all__ = ["limit_threads"]


def limit_threads(n: int = 1) -> None:
    """Cap every BLAS and OpenMP pool in this process at ``n`` threads (process-wide, persistent).

    Raises:
        ValueError: n < 1.
        ImportError: threadpoolctl is missing (it is what reaches numpy's bundled OpenBLAS).
    """
    if n < 1:
        msg = f"thread count must be ≥ 1, got {n}"
        raise ValueError(msg)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError as exc:  # pragma: no cover - dependency of the project
        msg = "limit_threads needs threadpoolctl (pip install threadpoolctl)"
        raise ImportError(msg) from exc
    faiss.omp_set_num_threads(n)
    threadpool_limits(limits=n)
