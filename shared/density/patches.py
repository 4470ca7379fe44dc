"""The lawn's patches: a bounded memory of grass patches, kNN density per patch, and the rarity map.

PatchCore's shape (Roth et al., CVPR 2022; anomalib ``models/image/patchcore``), on a lawn: the
embedder gives each view a grid of locally aware mid-level features (``shared.backbones``); the
patrol's patches become the memory; each new view's patches get a kNN density against it, the
densities make a map, and a cell whose density is at most τ is spared. Three choices differ from
PatchCore's, each measured on the simulator (docs/spots.md):

* **A random sample, not a coreset.** k-center greedy keeps the patrol's rare patches as readily
  as its grass — it covers the feature space — so a flower like one the patrol met looks common.
  A uniform sample keeps the patches as often as the lawn holds them, and the kNN density keeps
  meaning "how much of this does the lawn have". ``sampling = "coreset"`` is offered beside it.
* **Grass only.** Before the memory is fixed, the patrol's own rarest patches (``leave_out``,
  judged against the other views) are left out of it, so the lawn's flowers never count as grass.
* **Smoothed in log density** over the grid (σ in cells) before the threshold, as PatchCore
  smooths its anomaly map: a flower covers several cells, a lone odd cell is mostly noise.

While mowing, the memory follows the grass and never the flowers: only cells like the grass in
its own unit and clear of τ (``update.gate``, :func:`~shared.density.rules.learnable`) may replace
memory patches, at most ``update.per_view`` of them per view. The kNN is faiss's brute force or one numpy matrix product
(``knn``), optionally in a PCA projection of the memory (``project``) fitted at calibration and
kept with it. Pure: numpy, faiss and OpenCV; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import faiss
import numpy as np

from .errors import BankTooSmall, EmbeddingRejected, NotCalibrated
from .patch_knn import _SEED, fit_pca, kcenter_greedy, knn_matmul
from .rules import Action, density_from_distances, grass_spread, learnable, tau_from_rule
from .settings import FixedRule, PatchSettings, TauRule

__all__ = ["PatchMemory", "PatchState", "RarityVerdict", "fit_pca", "kcenter_greedy", "knn_matmul"]


@dataclass(frozen=True)
class RarityVerdict:
    """One view's rarity map and what it means for the blade.

    Attributes:
        density: (gh, gw) float64 ρ per cell (smoothed); rows far → near, columns left → right.
        spared: (gh, gw) bool, ρ ≤ τ.
        tau: τ it was compared with.
        action: the frame's decision derived from the map: ``spare`` when at least
            ``min_cells`` cells are spared, else ``mow``.
    """

    density: np.ndarray
    spared: np.ndarray
    tau: float
    action: Action

    @property
    def reason(self) -> str:
        n, total = int(self.spared.sum()), self.spared.size
        return f"spots: {n} of {total} cells rare (ρ ≤ τ)" if self.action == "spare" else f"common: {n} of {total} cells rare"


@dataclass(frozen=True)
class PatchState:
    """Everything needed to rebuild a memory exactly (what its snapshot holds).

    Attributes:
        grid: (gh, gw) cells per view.
        memory: (m, c) float32 patches; (0, c) during patrol.
        memory_view: (m,) int64 the patrol view each came from (-1: learned while mowing).
        patrol: (p, c) float16 the patrol's patches, kept until calibration.
        patrol_view: (p,) int64 their views.
        calibration: (v, gh, gw, c) float16 whole views kept to set τ again (each session).
        calibration_view: (v,) int64 their view numbers.
        tau: τ, None before calibration.
        views: patrol views offered so far.
        learned: patches learned while mowing.
        offset: (gh, gw) float64 each cell's typical log ρ against the view's (``by_position``; zeros: none).
        centre: (c,) float32 the projection's mean (``project``; None: no projection or not calibrated).
        basis: (c, d) float32 the projection's components, columns by falling variance.
        rare: (r, c) float16 the patrol's rare tail: the ``leave_out`` kept out of the memory and the
            calibration cells spared at τ (:meth:`PatchMemory.flower_like`; None: a snapshot from before it was kept).
    """

    grid: tuple[int, int]
    memory: np.ndarray
    memory_view: np.ndarray
    patrol: np.ndarray
    patrol_view: np.ndarray
    calibration: np.ndarray
    calibration_view: np.ndarray
    tau: float | None
    views: int
    learned: int
    offset: np.ndarray | None = None
    centre: np.ndarray | None = None
    basis: np.ndarray | None = None
    rare: np.ndarray | None = None


class PatchMemory:
    """Patches of one lawn (one backbone) with kNN densities per patch; patrol → calibrate → judge and learn.

    Args:
        grid: (gh, gw) cells per view.
        dim: C, channels per patch.
        settings: the memory's settings.

    Not thread-safe: one owner (the density core) calls it.
    """

    def __init__(self, grid: tuple[int, int], dim: int, settings: PatchSettings | None = None) -> None:
        self.settings = settings or PatchSettings()
        self.grid = (int(grid[0]), int(grid[1]))
        self.dim = int(dim)
        c = self.dim
        self._memory = np.zeros((0, c), np.float32)
        self._memory_view = np.zeros(0, np.int64)
        self._patrol: list[np.ndarray] = []  # one (gh·gw, c) float16 block per kept patrol view
        self._patrol_view: list[int] = []
        self._calibration = np.zeros((0, *self.grid, c), np.float16)
        self._calibration_view = np.zeros(0, np.int64)
        self._rare = np.zeros((0, c), np.float16)  # the patrol's rarest patches, left out of the memory (flower_like)
        self._tail: tuple[np.ndarray, np.ndarray] | None = None  # _rare projected, and its squared norms
        self.tau: float | None = None
        self._offset = np.zeros(self.grid, np.float64)  # per cell, subtracted from log ρ (by_position)
        self._grass: tuple[float, float] | None = None  # the calibration maps' median log ρ and σ⁺ (the learning gate's unit)
        if self.settings.project is not None and self.settings.project > c:
            raise ValueError(f"patches.project = {self.settings.project} is more than the patches' {c} channels; "
                             f"set it to at most {c}, or leave it out for the exact kNN")
        self._centre: np.ndarray | None = None  # the projection (project), fitted at calibration
        self._basis: np.ndarray | None = None
        self._search = self._memory  # (m, d) the memory as the kNN sees it (projected or not)
        self._search_sq = np.zeros(0, np.float32)  # (m,) its squared norms (knn = matmul)
        self.views = 0
        self.learned = 0

    @property
    def cells(self) -> int:
        return self.grid[0] * self.grid[1]

    @property
    def size(self) -> int:
        """Patches in the memory (0 before calibration)."""
        return len(self._memory)

    @property
    def patrol_views(self) -> int:
        return len(self._patrol)

    # -- patrol -------------------------------------------------------------------------
    def check(self, patches: object) -> np.ndarray:
        """``patches`` as (gh, gw, c) float32, or EmbeddingRejected (wrong shape, NaN/inf)."""
        p = np.asarray(patches)
        if p.shape != (*self.grid, self.dim):
            raise EmbeddingRejected(f"patches of shape {p.shape}, the memory holds {(*self.grid, self.dim)}", "dim")
        p = p.astype(np.float32)
        if not np.all(np.isfinite(p)):
            raise EmbeddingRejected("patches hold NaN or inf", "nonfinite")
        return p

    def add_patrol(self, patches: object) -> None:
        """One patrol view's (gh, gw, c) patches; beyond ``patrol_views`` a seeded reservoir of views is kept."""
        block = self.check(patches).reshape(self.cells, self.dim).astype(np.float16)
        view = self.views
        self.views += 1  # patrol views offered; seeds the reservoir
        cap = self.settings.patrol_views
        if len(self._patrol) < cap:
            self._patrol.append(block)
            self._patrol_view.append(view)
            return
        j = int(np.random.default_rng([_SEED, view]).integers(0, view + 1))
        if j < cap:
            self._patrol[j], self._patrol_view[j] = block, view

    def calibrate(self, rule: TauRule | None = None) -> float:
        """End of patrol: the memory (a grass-only sample of the patrol's patches) and τ.

        Raises:
            BankTooSmall: fewer patrol views than ``min_patrol_views``.
        """
        s = self.settings
        if len(self._patrol) < s.min_patrol_views:
            raise BankTooSmall(f"the patch memory needs at least {s.min_patrol_views} patrol views, it has {len(self._patrol)}")
        x = np.concatenate(self._patrol).astype(np.float32)
        view = np.repeat(np.asarray(self._patrol_view, np.int64), self.cells)
        rng = np.random.default_rng([_SEED, self.views])  # the same patrol gives the same memory
        want = min(len(x), round(s.memory / (1.0 - s.leave_out)))
        pick = kcenter_greedy(x, want, seed=_SEED) if s.sampling == "coreset" else np.sort(rng.choice(len(x), want, replace=False))
        cand, cand_view = x[pick], view[pick]
        if s.project is not None:
            self._centre, self._basis = fit_pca(cand, s.project)
        if s.leave_out > 0:
            z = self._project(cand)
            rho = self._densities(z, z, cand_view, cand_view, np.einsum("ij,ij->i", z, z))
            keep = rho > np.quantile(rho, s.leave_out)
            self._rare, self._tail = cand[~keep].astype(np.float16), None
            cand, cand_view = cand[keep], cand_view[keep]
        self._memory, self._memory_view = np.ascontiguousarray(cand), cand_view
        self._reindex()
        every = max(1, len(self._patrol) // s.calibration_views)
        kept = list(range(0, len(self._patrol), every))[: s.calibration_views]
        self._calibration = np.stack([self._patrol[i].reshape(*self.grid, self.dim) for i in kept])
        self._calibration_view = np.asarray([self._patrol_view[i] for i in kept], np.int64)
        self._patrol, self._patrol_view = [], []
        tau = self.recalibrate(rule)
        if s.leave_out > 0:  # the tail also holds what the map itself spares on the patrol's lawn (a look in many views too)
            spared = self._calibration[self._calibration_maps() <= tau]
            if len(spared) > s.memory:
                spared = spared[np.sort(rng.choice(len(spared), s.memory, replace=False))]
            self._rare, self._tail = np.concatenate([self._rare, spared.astype(np.float16)]), None
        return tau

    def recalibrate(self, rule: TauRule | None = None) -> float:
        """τ by ``rule`` (default: the settings') over the calibration views' maps against the memory as it is now."""
        self.tau = self.tau_for(rule)
        return self.tau

    def tau_for(self, rule: TauRule | None = None) -> float:
        """What :meth:`recalibrate` would set τ to by ``rule``, without setting it (the ``by_position`` offsets are set again)."""
        rule = rule or self.settings.tau
        if isinstance(rule, FixedRule):
            return float(rule.value)
        if not len(self._calibration):
            raise NotCalibrated("the patch memory has no calibration views; end the patrol first")
        self._offset = np.zeros(self.grid, np.float64)
        maps = self._calibration_maps()
        if self.settings.by_position:
            log_maps = np.log(maps)
            typical = np.median(log_maps, axis=0)
            self._offset = typical - float(np.median(typical))
            maps = np.exp(log_maps - self._offset)
        self._grass = grass_spread(np.log(maps))
        return tau_from_rule(rule, maps, min_cells=self.settings.min_cells)  # maps: (v, gh, gw)

    # -- mowing -------------------------------------------------------------------------
    def judge(self, patches: object) -> RarityVerdict:
        """The rarity map of a new view; the memory is unchanged.

        Raises:
            NotCalibrated: before :meth:`calibrate`.
            EmbeddingRejected: bad patches.
        """
        if self.tau is None or not len(self._memory):
            raise NotCalibrated("the patch memory is not calibrated: end the patrol first")
        density = self._map(self.check(patches), None)
        spared = density <= self.tau
        action: Action = "spare" if int(spared.sum()) >= self.settings.min_cells else "mow"
        return RarityVerdict(density, spared, self.tau, action)

    def flower_like(self, patches: object, cells: np.ndarray) -> np.ndarray | None:
        """Which of a view's ``cells`` ((gh, gw) bool) look like the patrol's rare tail rather than its grass.

        The tail is what the lawn itself held apart from its grass when the patrol met it: the
        patrol's rarest ``leave_out`` patches, kept out of the memory, and the calibration views'
        cells the map spares at τ (a flower met in many views is not among the rarest patches, but
        the map spares it: with them 66 % of the due spots on a flower were kept in a season
        against 42 % with the rarest alone, docs/season.md). A cell is like them when its
        k-th-neighbour density among them is higher than among the grass memory (both unsmoothed,
        no offsets): a spared plant in flower is, grass left to grow long beside it is not (it
        was in neither, and is nearer the grass). No constant of its own.

        Returns:
            (n,) bool, one per True of ``cells`` in row-major order; None without a rare tail
            (``leave_out`` 0, a snapshot from before it was kept, or not calibrated).
        """
        if not len(self._rare) or self.tau is None:
            return None
        k = self.settings.k
        if len(self._rare) < k:
            return None
        q = self._project(self.check(patches).reshape(self.cells, self.dim)[np.asarray(cells, bool).ravel()])
        if not len(q):
            return np.zeros(0, bool)
        if self._tail is None:  # the tail as the kNN sees it, once per tail
            rare = self._project(self._rare.astype(np.float32))
            self._tail = rare, np.einsum("ij,ij->i", rare, rare)
        rare, rare_sq = self._tail
        none = np.full(len(q), -2, np.int64)
        among_rare = self._densities(q, rare, none, np.full(len(rare), -1, np.int64), rare_sq)
        among_grass = self._densities(q, self._search, none, self._memory_view, self._search_sq)
        return among_rare > among_grass

    def learn(self, patches: object, verdict: RarityVerdict, cut: np.ndarray | None = None,
              centre: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Let the memory follow the grass: cells like it (``update.gate``), or on ground the blade cut, replace random patches.

        Args:
            cut: (gh, gw) bool, cells whose ground the disc cut this session (known from the pose
                and the blade): whatever grew there was cut, so they are grass (or stubble) however
                rare they look — how the memory learns the look of freshly cut grass.
            centre: the grass's median log ρ on the ground being mown (gate ``grass``; None: the calibration's).

        Returns:
            (slots, cells): the (j,) memory slots overwritten and the (j,) flat cell indices of
            ``patches`` written there; :meth:`put` with them replays it exactly.
        """
        u = self.settings.update
        if u.gate == "tau" or not len(self._calibration):  # no calibration views (a restored fixed τ): the ratio
            grass = verdict.density.ravel() > u.margin * verdict.tau
        else:
            if self._grass is None:  # a restored memory: its unit read again, as the maps are judged now
                self._grass = grass_spread(np.log(self._calibration_maps()))
            median, sigma = self._grass
            grass = learnable(verdict.density.ravel(), verdict.tau, median if centre is None else centre, sigma, u.below, u.guard)
        if cut is not None:
            grass |= np.asarray(cut, bool).ravel()
        common = np.flatnonzero(grass)
        if len(common) > u.per_view:
            common = np.sort(np.random.default_rng([_SEED, self.learned, 0]).choice(common, u.per_view, replace=False))
        if not len(common):
            return np.zeros(0, np.int64), common
        slots = np.random.default_rng([_SEED, self.learned, 1]).choice(len(self._memory), len(common), replace=False)
        self.put(slots, self.check(patches).reshape(self.cells, self.dim)[common])
        return slots, common

    def put(self, slots: np.ndarray, vectors: np.ndarray) -> None:
        """Overwrite memory ``slots`` with ``vectors`` (j, c): what :meth:`learn` did, for a replay."""
        self._memory[slots] = vectors
        if self._search is not self._memory:
            z = self._project(vectors)
            self._search[slots] = z
            self._search_sq[slots] = np.einsum("ij,ij->i", z, z)
        else:
            self._search_sq[slots] = np.einsum("ij,ij->i", self._memory[slots], self._memory[slots])
        self._memory_view[slots] = -1
        self.learned += len(slots)

    # -- state --------------------------------------------------------------------------
    def state(self) -> PatchState:
        patrol = np.concatenate(self._patrol) if self._patrol else np.zeros((0, self.dim), np.float16)
        return PatchState(
            grid=self.grid, memory=self._memory.copy(), memory_view=self._memory_view.copy(), patrol=patrol,
            patrol_view=np.asarray(self._patrol_view, np.int64), calibration=self._calibration.copy(),
            calibration_view=self._calibration_view.copy(), tau=self.tau, views=self.views, learned=self.learned,
            offset=self._offset.copy(),
            centre=None if self._centre is None else self._centre.copy(), basis=None if self._basis is None else self._basis.copy(),
            rare=self._rare.copy(),
        )

    @classmethod
    def from_state(cls, state: PatchState, settings: PatchSettings | None = None) -> PatchMemory:
        mem = cls(state.grid, state.memory.shape[1], settings)
        cells = mem.cells
        if state.memory_view.shape != (len(state.memory),) or len(state.patrol) != cells * len(state.patrol_view):
            raise ValueError("patch state: memory, patrol and their view numbers do not match")
        mem._memory = np.ascontiguousarray(state.memory, np.float32)
        if not np.all(np.isfinite(mem._memory)):  # one NaN patch would be every cell's nearest: ρ NaN, nothing spared
            raise ValueError("patch state: memory patches hold NaN or inf")
        mem._memory_view = np.asarray(state.memory_view, np.int64)
        blocks = np.asarray(state.patrol, np.float16).reshape(-1, cells, mem.dim)
        mem._patrol, mem._patrol_view = list(blocks), [int(v) for v in state.patrol_view]
        mem._calibration = np.asarray(state.calibration, np.float16)
        mem._calibration_view = np.asarray(state.calibration_view, np.int64)
        mem.tau, mem.views, mem.learned = state.tau, int(state.views), int(state.learned)
        if state.rare is not None:
            rare = np.asarray(state.rare, np.float16)
            if rare.ndim != 2 or rare.shape[1] != mem.dim:
                raise ValueError(f"patch state: rare patches of shape {rare.shape} for {mem.dim} channels")
            if not np.all(np.isfinite(rare)):  # NaN would make every spot "not like a flower": cut
                raise ValueError("patch state: rare patches hold NaN or inf")
            mem._rare = rare
        if state.offset is not None:
            offset = np.asarray(state.offset, np.float64)
            if offset.shape != mem.grid:
                raise ValueError(f"patch state: offset of shape {offset.shape} for a grid of {mem.grid}")
            mem._offset = offset
        if (state.basis is None) != (state.centre is None):
            raise ValueError("patch state: a projection needs both its centre and its basis")
        if state.basis is not None:
            basis, centre = np.asarray(state.basis, np.float32), np.asarray(state.centre, np.float32)
            if basis.shape != (mem.dim, mem.settings.project or 0) or centre.shape != (mem.dim,):
                raise ValueError(f"patch state: a projection of shape {basis.shape} where the settings ask for "
                                 f"{(mem.dim, mem.settings.project)} (patches.project)")
            mem._centre, mem._basis = centre, np.ascontiguousarray(basis)
        elif mem.settings.project is not None and mem.tau is not None:
            raise ValueError("patch state: calibrated without the projection the settings ask for (patches.project)")
        mem._reindex()
        return mem

    # -- internals ----------------------------------------------------------------------
    def _calibration_maps(self) -> np.ndarray:
        """(v, gh, gw) the calibration views' maps against the memory as it is now, over today's offsets."""
        return np.stack([self._map(v.astype(np.float32), view) for v, view in zip(self._calibration, self._calibration_view)])

    def _map(self, patches: np.ndarray, view: int | None) -> np.ndarray:
        """(gh, gw) smoothed ρ of one view's patches against the memory (leaving out ``view``'s own patches), over the cells' offsets."""
        q = self._project(patches.reshape(self.cells, self.dim))
        q_view = np.full(self.cells, -2 if view is None else view, np.int64)
        log = np.log(self._densities(q, self._search, q_view, self._memory_view, self._search_sq).reshape(self.grid))
        sigma = self.settings.smooth
        if sigma > 0:
            log = cv2.GaussianBlur(log.astype(np.float32), (0, 0), sigma, borderType=cv2.BORDER_REFLECT).astype(np.float64)
        return np.exp(log - self._offset)

    def _project(self, x: np.ndarray) -> np.ndarray:
        """(n, c) patches → (n, d) float32 as the kNN sees them: projected (``project``) or as they are."""
        if self._basis is None:
            return np.ascontiguousarray(x, np.float32)
        # in float64, so a patch projects to the same float32 alone (learned, replayed) or in a block (restored)
        return ((np.asarray(x, np.float64) - self._centre) @ self._basis.astype(np.float64)).astype(np.float32)

    def _reindex(self) -> None:
        """The memory as the kNN sees it, after the memory or the projection changed wholesale."""
        self._search = self._memory if self._basis is None else self._project(self._memory)
        self._search_sq = np.einsum("ij,ij->i", self._search, self._search)

    def _densities(self, q: np.ndarray, mem: np.ndarray, q_view: np.ndarray, mem_view: np.ndarray, mem_sq: np.ndarray) -> np.ndarray:
        """(n,) kNN density of queries ``q`` (n, d) among ``mem`` (m, d) (``mem_sq``: (m,) its squared norms, for ``knn = matmul``), patches of the query's own view and its ``neighbours`` left out."""
        k, nb = self.settings.k, self.settings.neighbours
        leaving_out = (q_view >= 0).any() and (mem_view >= 0).any()
        if leaving_out:  # most memory patches of any run of 2·nb + 1 views, all of which may be left out
            counts = np.bincount(mem_view[mem_view >= 0])
            same = int(np.convolve(counts, np.ones(2 * nb + 1, np.int64)).max())
        else:
            same = 0
        want = min(len(mem), k + same)
        if want < k:
            raise BankTooSmall(f"the patch memory holds {len(mem)} patches, fewer than k = {k}")
        if self.settings.knn == "faiss":
            d2, idx = faiss.knn(q, mem, want)
        else:
            d2, idx = knn_matmul(q, mem, mem_sq, want, indices=leaving_out)
        dist = np.sqrt(np.maximum(d2, 0.0))
        if not leaving_out:  # every neighbour is of another view
            return density_from_distances(dist[:, :k], self.settings.eps)
        mv, qv = mem_view[idx], q_view[:, None]
        other = (mv < 0) | (qv < 0) | (np.abs(mv - qv) > nb)
        order = np.argsort(~other, axis=1, kind="stable")[:, :k]  # the first k neighbours of another view
        picked = np.take_along_axis(dist, order, 1)
        if not np.take_along_axis(other, order, 1).all():
            raise BankTooSmall("too few patches of other views to leave a view's own patches out")
        return density_from_distances(picked, self.settings.eps)
