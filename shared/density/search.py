"""Exact-distance k-nearest neighbours among the bank's live points.

The index (``index``) only proposes candidate slots; their distances are then computed exactly
from the raw embeddings in float64 — ‖f − f_j‖₂ for ``l2``, 1 − cos(f, f_j) for ``cosine`` — so
every ρ uses true distances whatever the backend. Pure: numpy + faiss, no I/O.
"""

from __future__ import annotations

import faiss
import numpy as np

from .errors import BankTooSmall
from .index import NeighbourIndex

__all__ = ["CHUNK_ELEMENTS", "LastNearest", "NeighbourSearch"]

CHUNK_ELEMENTS = 8_000_000
"""Scratch elements per chunk of a distance computation (≤ 32 MB of float32)."""


class NeighbourSearch:
    """kNN over the bank's stores, which it reads but never writes.

    Args:
        raw: (capacity, d) float32 raw embeddings; rows 0..n-1 live.
        search: (capacity, d) float32 vectors the index searches (``raw`` itself under l2,
            the unit vectors under cosine).
        norms: (capacity,) float64 ‖raw‖, for cosine distances.
        index: The index that proposes candidates among ``search``.
        cosine: Whether distances are cosine (else Euclidean).
    """

    def __init__(
        self,
        raw: np.ndarray,
        search: np.ndarray,
        norms: np.ndarray,
        index: NeighbourIndex,
        *,
        cosine: bool,
    ) -> None:
        self._raw = raw
        self._search = search
        self._norms = norms
        self._index = index
        self._cosine = cosine
        self._dim = raw.shape[1]

    def knn(
        self,
        n: int,
        raw: np.ndarray,
        search: np.ndarray,
        k: int,
        exclude: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact-distance kNN of queries among the live points.

        Args:
            n: Live points (rows 0..n-1 of the stores).
            raw: (m, d) float32 raw queries, already validated (for exact distances).
            search: (m, d) float32 search-form queries (for the index).
            k: Neighbours wanted.
            exclude: (m,) slots to leave out, one per query (the query's own slot), or None.

        Returns:
            (distances (m, k) float64 ascending, slots (m, k) int64).

        Raises:
            BankTooSmall: fewer than k live points (k + 1 with ``exclude``).
        """
        need = k + (0 if exclude is None else 1)
        if n < need:
            msg = (
                f"the bank holds {n} points, fewer than the {need} a k={k} density needs; "
                f"patrol longer or lower k"
            )
            raise BankTooSmall(msg)
        cand = self._index.candidates(self._search, n, search, need)
        m = len(raw)
        out_d = np.empty((m, k), np.float64)
        out_s = np.empty((m, k), np.int64)
        step = max(1, CHUNK_ELEMENTS // (need * self._dim))
        for start in range(0, m, step):
            rows = slice(start, min(m, start + step))
            ex = None if exclude is None else exclude[rows]
            c = cand[rows]
            if c.shape[1] > need:
                c = self._shortlist(n, search[rows], c, need)
            dist = self._exact(raw[rows], c, ex)
            short = np.flatnonzero(np.isfinite(dist).sum(axis=1) < k)
            if len(short):  # an approximate index ran dry: answer those rows exactly
                c = c.copy()
                c[short] = _pad(self._flat(n, search[rows][short], need), c.shape[1])
                dist[short] = self._exact(
                    raw[rows][short], c[short], None if ex is None else ex[short]
                )
            order = np.argsort(dist, axis=1, kind="stable")[:, :k]
            out_d[rows] = np.take_along_axis(dist, order, 1)
            out_s[rows] = np.take_along_axis(c, order, 1)
        return out_d, out_s

    def _shortlist(self, n: int, search: np.ndarray, cand: np.ndarray, need: int) -> np.ndarray:
        """Keep the ``need`` of the (m, c) candidates nearest in full-space float32 L2 (FAISS).

        The float64 pass in :meth:`_exact` then runs on ``need`` points per query instead of c.
        """
        m, c = cand.shape
        q = np.ascontiguousarray(search, dtype=np.float32)
        sub = np.ascontiguousarray(cand, dtype=np.int64)
        vals = np.empty((m, need), np.float32)
        ids = np.empty((m, need), np.int64)
        faiss.knn_L2sqr_by_idx(
            faiss.swig_ptr(q),
            faiss.swig_ptr(self._search),
            faiss.swig_ptr(sub),
            self._dim,
            m,
            n,
            c,
            need,
            faiss.swig_ptr(vals),
            faiss.swig_ptr(ids),
            c,  # explicit stride: the default (-1) is mishandled by faiss-cpu 1.16
        )
        return ids

    def _flat(self, n: int, search: np.ndarray, c: int) -> np.ndarray:
        _, slots = faiss.knn(search, self._search[:n], c)
        return slots

    def _exact(self, raw: np.ndarray, cand: np.ndarray, exclude: np.ndarray | None) -> np.ndarray:
        """Exact distances from each query (m, d) to its candidates (m, c), float64; -1 → inf.

        float32 differences (exact for duplicates) summed in float64; cosine from float64 dots.
        """
        valid = cand >= 0
        if exclude is not None:
            valid &= cand != exclude[:, None]
        safe = np.where(valid, cand, 0)
        pts = self._raw[safe]  # (m, c, d) float32
        if self._cosine:
            dots = np.einsum("mcd,md->mc", pts, raw, dtype=np.float64)
            qn = np.linalg.norm(raw.astype(np.float64), axis=1)
            dist = np.maximum(1.0 - dots / (self._norms[safe] * qn[:, None]), 0.0)
        else:
            diff = pts - raw[:, None, :]
            dist = np.sqrt(np.einsum("mcd,mcd->mc", diff, diff, dtype=np.float64))
        return np.where(valid, dist, np.inf)


class LastNearest:
    """The nearest slot found for the last judged embedding, until the bank changes.

    So ``decide(f)`` then ``update(f, …)`` search once: the update reuses the neighbour the
    decision found, which under an approximate index is also the one the decision saw.
    """

    def __init__(self) -> None:
        self._entry: tuple[np.ndarray, int, float] | None = None

    def remember(self, vector: np.ndarray, slot: int, distance: float = float("inf")) -> None:
        """Keep ``slot`` (at ``distance``) as the nearest neighbour of ``vector`` (d,) (copied)."""
        self._entry = (vector.copy(), slot, distance)

    def recall(self, vector: np.ndarray) -> int | None:
        """The remembered slot if ``vector`` (d,) is the one remembered, else None."""
        found = self.recall_with_distance(vector)
        return None if found is None else found[0]

    def recall_with_distance(self, vector: np.ndarray) -> tuple[int, float] | None:
        """(slot, distance) if ``vector`` (d,) is the one remembered, else None."""
        if self._entry is None or not np.array_equal(self._entry[0], vector):
            return None
        return self._entry[1], self._entry[2]

    def forget(self) -> None:
        """The bank changed: slots may now hold other points."""
        self._entry = None


def _pad(slots: np.ndarray, width: int) -> np.ndarray:
    if slots.shape[1] >= width:
        return slots[:, :width]
    pad = np.full((len(slots), width - slots.shape[1]), -1, np.int64)
    return np.concatenate([slots, pad], axis=1)
