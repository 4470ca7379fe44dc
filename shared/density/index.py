"""Neighbour search backends for the memory bank: exact flat, PCA + re-rank, IVF.

An index only *proposes* candidate slots for a query; the bank computes their exact distances
and keeps the k nearest, so every reported ρ uses true distances whatever the backend. The bank
owns the vectors in a preallocated (capacity, d) float32 store whose slots 0..n-1 are live; an
index mirrors that store and is told about every write and deletion (by slot).

* :class:`FlatIndex`: exact. A FAISS flat L2 scan (``faiss.knn``, the kernel behind
  ``IndexFlatL2.search``) straight over the bank's store, so writes and deletions cost nothing and
  no second copy is kept. Measured against ``IndexIDMap2(IndexFlatL2).remove_ids`` in
  bench/density.py.
* :class:`PcaIndex`: a flat scan in a ``dim``-dimensional PCA subspace fitted at calibration
  (randomised SVD, fixed seed), ``refine × k`` candidates re-ranked exactly by the bank. Writes
  and deletions are O(dim); drift away from the subspace costs recall, never correctness of the
  distances.
* :class:`IvfIndex`: FAISS IVF-Flat on k-means cells fitted at calibration; ``nprobe`` cells are
  scanned; slot ids with a hash-table direct map so deletion touches one cell only.

Before :meth:`NeighbourIndex.train` the approximate indices answer exactly (flat scan), so a
bank can be queried during patrol.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import faiss
import numpy as np

from .settings import FlatIndexSettings, IndexSettings, IvfIndexSettings, PcaIndexSettings

__all__ = ["FlatIndex", "IvfIndex", "NeighbourIndex", "PcaIndex", "make_index"]

_PCA_SEED = 20251  # fixed: a refit on the same bank gives the same subspace
_KMEANS_SEED = 1234


def _flat_candidates(store: np.ndarray, n: int, queries: np.ndarray, c: int) -> np.ndarray:
    _, slots = faiss.knn(queries, store[:n], min(c, n))
    return slots


class NeighbourIndex(ABC):
    """Proposes candidate neighbours among the bank's live slots."""

    #: How many candidates per requested neighbour the bank should ask for.
    refine: int = 1

    @property
    def trained(self) -> bool:
        """Whether fitted structures are in use (False: exact flat scan)."""
        return True

    def train(self, store: np.ndarray, n: int) -> None:  # noqa: B027 - flat needs no training
        """Fit on the live points ``store[:n]`` (n, d) and index them."""

    def write(self, store: np.ndarray, slots: np.ndarray) -> None:  # noqa: B027
        """The vectors at ``slots`` (m,) of ``store`` (capacity, d) were (over)written."""

    def delete(self, store: np.ndarray, slot: int, last: int) -> None:  # noqa: B027
        """``slot`` was deleted and the point at ``last`` moved into it (``slot == last``: none)."""

    @abstractmethod
    def candidates(self, store: np.ndarray, n: int, queries: np.ndarray, c: int) -> np.ndarray:
        """Candidate slots, nearest first as far as the index can tell.

        Args:
            store: (capacity, d) float32 search vectors; rows 0..n-1 live.
            n: Live points.
            queries: (m, d) float32 search vectors.
            c: Candidates wanted per query (≤ n).

        Returns:
            (m, c') int64 slots, c' ≥ c where the index re-ranks; -1 pads where a cell ran dry.
        """

    def state(self) -> dict[str, np.ndarray]:
        """Fitted parameters to snapshot (arrays only)."""
        return {}

    def load_state(self, state: dict[str, np.ndarray], store: np.ndarray, n: int) -> None:  # noqa: B027
        """Restore fitted parameters from :meth:`state` and index ``store[:n]`` with them."""


class FlatIndex(NeighbourIndex):
    """Exact: a FAISS L2 scan over the bank's own store (no copy, free updates)."""

    def candidates(self, store: np.ndarray, n: int, queries: np.ndarray, c: int) -> np.ndarray:
        return _flat_candidates(store, n, queries, c)


class PcaIndex(NeighbourIndex):
    """Flat scan in a PCA subspace, ``refine × c`` candidates for exact re-ranking.

    Args:
        dim: The bank's d.
        capacity: The bank's capacity (size of the projected store).
        settings: ``dim`` (subspace size, clipped to min(d, N) at fit) and ``refine``.
    """

    def __init__(self, dim: int, capacity: int, settings: PcaIndexSettings) -> None:
        self._d = dim
        self._capacity = capacity
        self._target = settings.dim
        self.refine = settings.refine
        self._mean: np.ndarray | None = None
        self._components: np.ndarray | None = None  # (d, r)
        self._projected: np.ndarray | None = None  # (capacity, r)

    @property
    def trained(self) -> bool:
        return self._components is not None

    def train(self, store: np.ndarray, n: int) -> None:
        x = store[:n]
        r = min(self._target, self._d, n)
        self._mean = x.mean(axis=0, dtype=np.float64).astype(np.float32)
        self._components = _top_components(x - self._mean, r)
        self._reindex(store, n)

    def write(self, store: np.ndarray, slots: np.ndarray) -> None:
        if self.trained:
            self._projected[slots] = self._project(store[slots])

    def delete(self, store: np.ndarray, slot: int, last: int) -> None:
        if self.trained and slot != last:
            self._projected[slot] = self._projected[last]

    def candidates(self, store: np.ndarray, n: int, queries: np.ndarray, c: int) -> np.ndarray:
        if not self.trained:
            return _flat_candidates(store, n, queries, c)
        _, slots = faiss.knn(self._project(queries), self._projected[:n], min(c * self.refine, n))
        return slots

    def state(self) -> dict[str, np.ndarray]:
        if not self.trained:
            return {}
        return {"pca_mean": self._mean.copy(), "pca_components": self._components.copy()}

    def load_state(self, state: dict[str, np.ndarray], store: np.ndarray, n: int) -> None:
        if "pca_components" not in state:
            return
        self._mean = np.ascontiguousarray(state["pca_mean"], dtype=np.float32)
        self._components = np.ascontiguousarray(state["pca_components"], dtype=np.float32)
        self._reindex(store, n)

    def _reindex(self, store: np.ndarray, n: int) -> None:
        self._projected = np.zeros((self._capacity, self._components.shape[1]), np.float32)
        for start in range(0, n, 8192):
            stop = min(n, start + 8192)
            self._projected[start:stop] = self._project(store[start:stop])

    def _project(self, x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray((x - self._mean) @ self._components, dtype=np.float32)


class IvfIndex(NeighbourIndex):
    """FAISS IVF-Flat with slot ids; ``nprobe`` of ``nlist`` k-means cells scanned per query.

    Args:
        dim: The bank's d.
        capacity: The bank's capacity.
        settings: ``nlist`` (None: min(4·√N, N/39) at fit) and ``nprobe``.
    """

    def __init__(self, dim: int, capacity: int, settings: IvfIndexSettings) -> None:
        self._d = dim
        self._nlist = settings.nlist
        self._nprobe = settings.nprobe
        self._occupied = np.zeros(capacity, bool)
        self._quantizer: faiss.IndexFlatL2 | None = None
        self._ivf: faiss.IndexIVFFlat | None = None

    @property
    def trained(self) -> bool:
        return self._ivf is not None

    def train(self, store: np.ndarray, n: int) -> None:
        nlist = self._nlist or max(1, min(int(4 * math.sqrt(n)), n // 39))
        nlist = min(nlist, n)
        kmeans = faiss.Kmeans(self._d, nlist, niter=20, seed=_KMEANS_SEED, verbose=False)
        kmeans.train(np.ascontiguousarray(store[:n]))
        self._build(np.ascontiguousarray(kmeans.centroids, dtype=np.float32), store, n)

    def write(self, store: np.ndarray, slots: np.ndarray) -> None:
        if not self.trained:
            return
        slots = np.asarray(slots, dtype=np.int64)
        self._remove(slots[self._occupied[slots]])
        self._ivf.add_with_ids(np.ascontiguousarray(store[slots]), slots)
        self._occupied[slots] = True

    def delete(self, store: np.ndarray, slot: int, last: int) -> None:
        if not self.trained:
            return
        self._remove(np.array(sorted({slot, last}), dtype=np.int64))
        self._occupied[[slot, last]] = False
        if slot != last:
            self.write(store, np.array([slot], dtype=np.int64))

    def candidates(self, store: np.ndarray, n: int, queries: np.ndarray, c: int) -> np.ndarray:
        if not self.trained:
            return _flat_candidates(store, n, queries, c)
        _, slots = self._ivf.search(queries, c)
        return slots

    def state(self) -> dict[str, np.ndarray]:
        if not self.trained:
            return {}
        centroids = self._quantizer.reconstruct_n(0, self._quantizer.ntotal)
        return {"ivf_centroids": np.ascontiguousarray(centroids, dtype=np.float32)}

    def load_state(self, state: dict[str, np.ndarray], store: np.ndarray, n: int) -> None:
        if "ivf_centroids" in state:
            self._build(np.ascontiguousarray(state["ivf_centroids"], dtype=np.float32), store, n)

    def _build(self, centroids: np.ndarray, store: np.ndarray, n: int) -> None:
        self._quantizer = faiss.IndexFlatL2(self._d)
        self._quantizer.add(centroids)
        self._ivf = faiss.IndexIVFFlat(self._quantizer, self._d, len(centroids), faiss.METRIC_L2)
        self._ivf.set_direct_map_type(faiss.DirectMap.Hashtable)
        self._ivf.nprobe = min(self._nprobe, len(centroids))
        self._occupied[:] = False
        if n:
            self.write(store, np.arange(n, dtype=np.int64))

    def _remove(self, slots: np.ndarray) -> None:
        if len(slots):
            slots = np.ascontiguousarray(slots, dtype=np.int64)
            self._ivf.remove_ids(faiss.IDSelectorArray(len(slots), faiss.swig_ptr(slots)))


def make_index(settings: IndexSettings, dim: int, capacity: int) -> NeighbourIndex:
    """Build the index the settings name, for a bank of ``dim`` × ``capacity``."""
    if isinstance(settings, FlatIndexSettings):
        return FlatIndex()
    if isinstance(settings, PcaIndexSettings):
        return PcaIndex(dim, capacity, settings)
    if isinstance(settings, IvfIndexSettings):
        return IvfIndex(dim, capacity, settings)
    msg = f"unknown index settings {settings!r}"
    raise TypeError(msg)


def _top_components(
    centred: np.ndarray, r: int, oversample: int = 16, power: int = 3
) -> np.ndarray:
    """Top-r principal directions of ``centred`` (n, d) by randomised SVD (Halko et al. 2011).

    Returns:
        float32 (d, r) with orthonormal columns.
    """
    n, d = centred.shape
    width = min(d, n, r + oversample)
    rng = np.random.default_rng(_PCA_SEED)
    y = centred @ rng.standard_normal((d, width), dtype=np.float32)  # (n, width)
    for _ in range(power):
        y, _ = np.linalg.qr(y)
        y, _ = np.linalg.qr(centred.T @ y)  # (d, width)
        y = centred @ y
    q, _ = np.linalg.qr(y)  # (n, width)
    _, _, vt = np.linalg.svd(q.T @ centred, full_matrices=False)  # (width, d)
    return np.ascontiguousarray(vt[:r].T, dtype=np.float32)
