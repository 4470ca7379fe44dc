"""Typed settings of the density core (ARCHITECTURE §4), validated before anything is built.

One frozen pydantic model, :class:`DensitySettings`, with two tagged unions: the τ rule (tag
``rule``) and the neighbour index (tag ``type``; a bare string such as ``"pca"`` is accepted as
shorthand for that index with its defaults).

Defaults and why:

* ``metric="l2"``: the paper's formula (eq. for ρ, §III-B) is Euclidean, and so is σ_D, so ρ and
  σ_D share one geometry and unit. ``"cosine"`` reproduces the authors' code (scikit-learn
  ``metric="cosine"``); its distances are reported as the cosine distance 1 − cos(a, b), exactly
  what scikit-learn returns, so a τ tuned with their code carries over.
* ``k=10``: one of the two values the paper used (10 and 50).
* ``tau=patrol-mean``: the authors' rule; needs no tuning per lawn.
* ``update="replace-oldest"`` with ``window="patrol"``: the paper text ("the new embedding replaces
  the older one"), keeping the bank at its patrol size so that densities stay on the scale τ was
  calibrated on (kNN distances shrink as a bank grows).
* ``capacity=20000``: the paper's whole 20,840-frame collection rounded down; 164 MB at d=2048.
* ``index="flat"``: exact. ``"pca"`` / ``"ivf"`` are the faster approximate options measured in
  docs/bench-density.md.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.config import FALSE_IS_NONE, SERVICE_KEYS
from shared.density.places import OvergrowthSettings, PlaceSettings

__all__ = [
    "DensityCoreSettings",
    "PatchSettings",
    "PatchUpdateSettings",
    "PatrolSettings",
    "DensitySection",
    "DensitySettings",
    "FixedRule",
    "FlatIndexSettings",
    "IndexSettings",
    "IvfIndexSettings",
    "Metric",
    "NormBounds",
    "CappedDeviationRule",
    "GrassDeviationRule",
    "PatrolMeanRule",
    "PcaIndexSettings",
    "SpareShareRule",
    "TauRule",
    "ViewDeviationRule",
    "UpdatePolicy",
]

Metric = Literal["l2", "cosine"]
UpdatePolicy = Literal["replace-oldest", "mow-removes-nearest", "none", "per-place", "novelty"]


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PatrolMeanRule(_Frozen):
    """τ = mean kNN density of the patrol points, each excluding itself (the authors' code)."""

    rule: Literal["patrol-mean"] = "patrol-mean"


class FixedRule(_Frozen):
    """τ = a hand-tuned value, as in the paper's mock-up experiment (units: 1/distance)."""

    rule: Literal["fixed"] = "fixed"
    value: float = Field(gt=0, allow_inf_nan=False)


class SpareShareRule(_Frozen):
    """τ such that ``share`` of the patrol points would be spared (ρ ≤ τ).

    An adaptive rewilding share: "spare about 15 % of my lawn" is ``share=0.15``.
    """

    rule: Literal["spare-share"] = "spare-share"
    share: float = Field(gt=0, lt=1)


class GrassDeviationRule(_Frozen):
    """τ = the patrol's typical density, ``z`` robust deviations down (in log ρ; the spread read above the median).

    It asks "how unlike the lawn's grass", not "how much to spare": the median and MAD of the
    patrol's densities are the grass's (while flowers cover less than half of the patrol), so the
    share spared follows how many flowers there are instead of being fixed beforehand. The spread
    is read above the median only: the patrol's own plants lie below it and would widen it (on
    the simulator a full MAD put τ lower on a lawn with more clover and lost half its plants).
    """

    rule: Literal["grass-deviation"] = "grass-deviation"
    z: float = Field(gt=0, le=20, allow_inf_nan=False)


class ViewDeviationRule(_Frozen):
    """τ from the patrol's views, not its cells: each calibration view's ``min_cells``-th rarest cell, ``z`` robust deviations down.

    A view is spared when ``min_cells`` of its cells have ρ ≤ τ, so each calibration view is
    judged by that statistic, s_v = its ``min_cells``-th smallest log ρ (after the ``by_position``
    offsets), and τ = exp(median_v(s) − z · σ⁺_v), σ⁺_v = 1.4826 · the median deviation of the
    s_v above their median (the grass's side: the patrol's plant views lie below). Its unit is
    the lawn's own view-to-view variation of its rarest cells, which a wide lawn (real photos,
    cell σ 0.15) and a tight one (the simulator, 0.055) both carry, where a z in cell
    deviations (``grass-deviation``) had to be tuned to one of them (issue 31, docs/spots.md).
    For a frame bank (one ρ per view) s_v is the view's ρ and the rule is ``grass-deviation``.
    """

    rule: Literal["view-deviation"] = "view-deviation"
    z: float = Field(gt=0, le=20, allow_inf_nan=False)


class CappedDeviationRule(_Frozen):
    """τ = the lower of the grass-deviation τ at ``z`` (a floor of deviation) and the ``share`` quantile (a ceiling on the ground spared).

    A cell is spared only when it is both ``z`` robust deviations below the patrol's typical cell
    and among the rarest ``share`` of the ground. While mowing the share is read on the last
    ``share_window`` views, as for ``spare-share``, so the ceiling holds on the ground being mown
    however far it drifts from the patrol's look (cut grass looks rarer than the patrol's), while
    the floor keeps a lawn with no plants from sparing its commonest grass.
    """

    rule: Literal["capped-deviation"] = "capped-deviation"
    z: float = Field(gt=0, le=20, allow_inf_nan=False)
    share: float = Field(gt=0, lt=1)


TauRule = Annotated[
    PatrolMeanRule | FixedRule | SpareShareRule | GrassDeviationRule | ViewDeviationRule | CappedDeviationRule,
    Field(discriminator="rule"),
]


class FlatIndexSettings(_Frozen):
    """Exact search: a FAISS flat L2 scan over the whole bank."""

    type: Literal["flat"] = "flat"


class PcaIndexSettings(_Frozen):
    """Approximate: flat scan in a PCA subspace fitted at calibration, then exact re-ranking.

    ``refine × k`` candidates are taken from the ``dim``-dimensional scan and their exact distances
    in the full space decide the k neighbours, so a reported ρ always uses true distances.
    """

    type: Literal["pca"] = "pca"
    dim: int = Field(128, ge=1)
    refine: int = Field(8, ge=1)


class IvfIndexSettings(_Frozen):
    """Approximate: FAISS IVF-Flat (k-means cells fitted at calibration), ``nprobe`` cells scanned.

    ``nlist=None`` picks min(4·√N, N/39) cells for a bank of N points at calibration.
    """

    type: Literal["ivf"] = "ivf"
    nlist: int | None = Field(None, ge=1)
    nprobe: int = Field(32, ge=1)


IndexSettings = Annotated[
    FlatIndexSettings | PcaIndexSettings | IvfIndexSettings, Field(discriminator="type")
]


class DensitySettings(_Frozen):
    """Everything that decides a density, a τ and a bank update (ARCHITECTURE §4).

    Attributes:
        k: Neighbours in ρ(f) = k / (Σ_{j∈N_k} d(f, f_j) + ε) (paper §III-B).
        metric: ``l2`` (paper text) or ``cosine`` (authors' code, distance 1 − cos).
        eps: ε of the density formula; > 0 so duplicates give a finite ρ.
        tau: How τ is set after patrol.
        update: How the bank follows the lawn in the mow stage (see ``policies``).
        window: Size the ``replace-oldest`` ring keeps in the mow stage: ``patrol`` = the bank size
            at calibration (paper: each new embedding replaces an older one), ``capacity`` = grow
            to ``capacity`` first, then replace the oldest.
        capacity: Hard bound on the points held, in every stage and policy.
        index: Neighbour search backend.
        same_quantile: ``novelty`` (and ``per-place`` without a pose): a view whose nearest bank
            point is closer than this quantile of the patrol points' nearest-neighbour distances
            counts as the same look and overwrites that point instead of adding a vote.
        learn_margin: a mow-stage view may enter the bank (as ``update`` says) only when its ρ
            is above this multiple of τ — grass with a margin, whatever a rule above the density
            decided — so a run of flowers never teaches the bank to mow the next (issue 23;
            ``mow-removes-nearest`` is the paper's and ignores it). None (the default): every view,
            as before. Off by default, decided by measurement (issue 37, docs/analysis.md): on real
            photos in one sequence 1.5 spares 97 % of the flowers against 60 % (bench/real_photos.py
            --set density.learn_margin=1.5), but on the season's growing lawn (seed 0, 12 weeks) the
            bank stops following the grown grass and by week 9 nothing is mown (tall grass 45 %).
            For one session over a lawn that does not change (a photo set, a one-off run).
    """

    k: int = Field(10, ge=1)
    metric: Metric = "l2"
    eps: float = Field(1e-8, gt=0, allow_inf_nan=False)
    tau: TauRule = SpareShareRule(share=0.2)
    update: UpdatePolicy = "per-place"
    window: Literal["patrol", "capacity"] = "patrol"
    capacity: int = Field(20_000, ge=2)
    index: IndexSettings = FlatIndexSettings()
    same_quantile: float = Field(0.5, gt=0, lt=1)
    learn_margin: float | None = Field(None, ge=1.0, le=100.0, allow_inf_nan=False)

    @field_validator("index", mode="before")
    @classmethod
    def _index_shorthand(cls, value: Any) -> Any:
        return {"type": value} if isinstance(value, str) else value

    @field_validator("tau", mode="before")
    @classmethod
    def _tau_shorthand(cls, value: Any) -> Any:
        return {"rule": value} if isinstance(value, str) else value

    @model_validator(mode="after")
    def _capacity_holds_k(self) -> DensitySettings:
        if self.capacity < self.k + 1:
            msg = (
                f"capacity={self.capacity} cannot hold k+1={self.k + 1} points, which calibration "
                f"needs (each patrol point's k neighbours exclude itself); raise capacity or "
                f"lower k"
            )
            raise ValueError(msg)
        return self


class NormBounds(_Frozen):
    """L2 norms ‖f‖₂ an embedding may have before a service journals it or the bank learns it.

    A finite but absurd vector (all zeros, 1e38 everywhere) is a fault upstream, not a plant: one
    moves σ_D and the centroid without limit, and a patrol bank never unlearns it. Kept apart from
    :class:`DensitySettings` because it guards the input, not the bank: changing a bound must not
    discard a calibrated bank.

    Measured EfficientNet-Lite0 norms are 6–21 (scikit-image's photos, and blank black, white and
    green frames; ReLU6 caps them at 6·√1280 ≈ 215); ResNet50 pooled features are of the same
    order. The defaults leave ≥ 60× room below and ≥ 4× above that, and the relative bound adapts
    to the lawn once the bank holds enough points. A bound is switched off only explicitly, with
    ``false`` (TOML) or ``null``.

    Attributes:
        min_norm: Absolute lower bound (None: off). A near-zero vector under cosine is refused
            whatever this says, since it has no direction.
        max_norm: Absolute upper bound (None: off).
        relative_factor: f: once the bank holds ``relative_after`` points, refuse norms outside
            [m / f, m · f], m the bank's median norm (None: off).
        relative_after: Bank size from which the relative bound applies (a median of a handful
            of points says little).
    """

    min_norm: float | None = Field(
        0.1, gt=0, allow_inf_nan=False, description="refuse embeddings with a smaller L2 norm (false: off)"
    )
    max_norm: float | None = Field(
        1000.0, gt=0, allow_inf_nan=False, description="refuse embeddings with a larger L2 norm (false: off)"
    )
    relative_factor: float | None = Field(
        10.0, gt=1, allow_inf_nan=False,
        description="refuse norms outside [median/f, median·f] of the bank's norms (false: off)",
    )
    relative_after: int = Field(
        20, ge=1, description="bank size from which the relative bound applies"
    )

    @field_validator("min_norm", "max_norm", "relative_factor", mode="before")
    @classmethod
    def _false_is_off(cls, value: Any) -> Any:
        return None if value is False else value  # TOML has no null: `max_norm = false`

    @model_validator(mode="after")
    def _ordered(self) -> NormBounds:
        if self.min_norm is not None and self.max_norm is not None and self.min_norm >= self.max_norm:
            msg = f"min_norm={self.min_norm} must be below max_norm={self.max_norm}"
            raise ValueError(msg)
        return self


class PatchUpdateSettings(_Frozen):
    """How the patch memory follows the lawn while mowing: grass only, a few cells a view (docs/spots.md, "The learning gate").

    ``gate = "grass"``: a cell may enter when its log ρ is at least the grass's median − ``below`` σ⁺
    (σ⁺ the calibration's robust spread; the median the last ``share_window`` views' cells, so it
    follows the ground as it is mown, the calibration's before) and ``guard`` σ⁺ above log τ (never a
    cell spared or near it). ``gate = "tau"``, the rule before: ρ > ``margin`` · τ, a ratio that is
    7 σ⁺ of the simulator's grass and 2 of the photos', so the simulator's memory learned nothing.
    """

    gate: Literal["grass", "tau"] = "grass"
    below: float = Field(1.0, ge=0, le=10, description="gate grass: the cell's log ρ ≥ the grass median − below · σ⁺")
    guard: float = Field(1.0, ge=0, le=10, description="gate grass: and log ρ > log τ + guard · σ⁺")
    margin: float = Field(1.5, ge=1.0, description="gate tau: a cell may enter the memory only if ρ > margin · τ")
    per_view: int = Field(4, ge=0, description="cells of one view that may enter (0: the memory stays as the patrol left it)")


class PatchSettings(_Frozen):
    """The rarity map: patches of each view against a grass-only memory of the patrol's patches (shared.density.patches).

    Attributes:
        k: neighbours in each patch's density ρ = k / Σ d (the frame's formula, per patch).
        memory: patches the memory keeps (bounded).
        sampling: ``random`` (a uniform sample: keeps how often the lawn holds a look) or
            ``coreset`` (PatchCore's k-center greedy: covers every look once).
        leave_out: share of the patrol's own rarest patches kept out of the memory.
        smooth: σ, in cells, of the Gaussian over the log-density map (0: none).
        tau: how τ is set at the end of patrol (and each session): by default ``capped-deviation``
            z 2, share 0.15 — a cell is spared when 2 robust deviations below the grass's typical
            log ρ and among the rarest 15 % of the ground being mown (the last ``share_window``
            views). Chosen by measurement on both (issue 31, docs/spots.md): on the real photos
            (bench/real_photos.py) 99 % of the flower photos spared and 79 % of the grass photos
            mown frozen, 93 % / 87 % sequential; on the demo's seeds 0–2 (bench/spots_curve.py)
            98.8–99.5 % of the plants kept and 48–52 % of the grass mown (learning gate grass). The old default,
            ``grass-deviation`` z 6, was chosen on the simulator and spares 14 % of the flower
            photos; ``spare-share`` is a share of the ground (cells); ``view-deviation`` reads z in
            the patrol views' deviations (loses seed 1's plants on the simulator).
        min_cells: the frame's decision is ``spare`` when at least this many cells are.
        patrol_views: patrol views kept for calibration (a seeded reservoir beyond).
        min_patrol_views: fewest patrol views to calibrate on.
        calibration_views: patrol views kept to set τ again each session.
        share_window: with τ by a share (``spare-share``, ``capped-deviation``, an operator's): the views whose
            cells set τ while mowing — τ follows the share's quantile of the last ``share_window``
            views' ground, once that many were judged (0: τ stays the patrol's or the session's).
            The patrol's cells are not the ground being mown (the lawn looks rarer once cut,
            docs/real-photos.md), so a τ set on them spared 21–22 % for an aim of 15 % in a first
            session (docs/season.md); 60 views are ~9 m of the demo's drive.
        by_position: judge each cell against grass seen at the same place in the view: its
            typical log ρ (the calibration views' median there) is taken off before τ. A CNN
            sees the view's border cells with padding in their field, so border grass and
            border flowers alike look more common than in the middle (docs/spots.md).
        neighbours: patrol views either side of a view whose patches are left out with its own
            when the patrol judges itself (leave-out and τ): consecutive views overlap, so a
            plant's patches in the next view would make it look common to itself (0 by
            default: on the simulator's demo it moved plants kept by −3 to +7 points, no better overall;
            docs/spots.md).
        knn: how the patches' neighbours are found: ``matmul`` (the default since issue 34: one
            numpy matrix product per frame, ‖m‖² − 2 q·m, and a partial sort for the k nearest;
            exact: 100 % of cells and frames decided alike on the real photos' folds and sim seeds
            0–1, 2.4–2.9× less CPU at one thread; bench/rarity_projection.py, bench/rarity_cost.py,
            docs/bench-rarity.md) or ``faiss`` (faiss's brute force, the path before).
        project: PCA dimensions of the kNN (None: the patches' own, exact). Fitted on the
            patrol's memory candidates at calibration (PatchCore projects to 128 for its coreset),
            kept with the memory and applied to every patch judged or learned. Not the default:
            agreement with the exact map and its speed on the simulator and the real photos are in
            docs/bench-rarity.md (``bench/rarity_cost.py``, ``bench/rarity_projection.py``).
    """

    k: int = Field(3, ge=1)
    eps: float = Field(1e-8, gt=0, allow_inf_nan=False)
    memory: int = Field(4000, ge=16, le=200_000)
    sampling: Literal["random", "coreset"] = "random"
    leave_out: float = Field(0.1, ge=0, lt=0.5)
    smooth: float = Field(1.0, ge=0, le=5)
    tau: TauRule = CappedDeviationRule(z=2.0, share=0.15)
    min_cells: int = Field(2, ge=1)
    patrol_views: int = Field(300, ge=1, le=5000)
    min_patrol_views: int = Field(10, ge=2)
    calibration_views: int = Field(60, ge=1)
    share_window: int = Field(60, ge=0, le=2000)
    by_position: bool = True
    neighbours: int = Field(0, ge=0, le=50)
    update: PatchUpdateSettings = PatchUpdateSettings()
    knn: Literal["faiss", "matmul"] = "matmul"
    project: int | None = Field(None, ge=2, le=4096)

    @field_validator("tau", mode="before")
    @classmethod
    def _tau_shorthand(cls, value: Any) -> Any:
        return {"rule": value} if isinstance(value, str) else value


class DensitySection(BaseModel):
    """The ``[density]`` table and ``threads`` of a density service settings file, for offline tools.

    Tools read the same file the density service does without depending on the service's
    package. The service's other settings (bus, state, patrol: ``service_keys``) may be in the
    file and are not theirs to check; any other key is refused (:func:`shared.config.load_settings`).
    """

    model_config = ConfigDict(extra="forbid")
    service: ClassVar[str] = "the density service"
    service_keys: ClassVar[frozenset[str]]  # set below, once DensityCoreSettings exists
    density: DensitySettings = Field(default_factory=DensitySettings)
    threads: int = Field(default=1, ge=1, le=64, description="BLAS/OpenMP threads")


class PatrolSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    switch_after_n: int | None = Field(default=200, ge=1, description="switch to mowing after this many patrol embeddings (None: never)")
    switch_after_s: float | None = Field(default=None, gt=0, description="switch to mowing after this long in patrol (None: never)")
    min_interval_s: float = Field(default=0.0, ge=0, description="keep at most one patrol embedding per interval (travel proxy without odometry)")


class DensityCoreSettings(BaseModel):
    """What the patrol → mow state machine needs (:class:`shared.density.core.DensityCore`).

    The density service adds its bus and state directory; the season simulation uses these alone.
    """

    model_config = ConfigDict(extra="forbid")
    density: DensitySettings = Field(default_factory=DensitySettings)
    patrol: PatrolSettings = Field(default_factory=PatrolSettings)
    norm: NormBounds = Field(
        default_factory=NormBounds,
        description="L2 norms an embedding may have before it is journalled or learned; a bound set to false is off",
    )
    snapshot_every_s: float = Field(default=60.0, gt=0, description="periodic snapshot while the bank changes")
    recalibrate: Literal["never", "each-session"] = Field(
        default="each-session",
        description="each-session: at the first mow-stage embedding of a new session (none for session_gap_s before it) τ is "
        "set again by its rule on the bank as it is now, so the spared share follows the lawn as it grows and flowers; "
        "never: τ stays as the patrol set it. A restart within a session (a crash) keeps τ",
    )
    session_gap_s: float = Field(
        default=3600.0, gt=0, allow_inf_nan=False,
        description="embeddings this far apart in time (frame capture times) belong to different sessions",
    )
    places: PlaceSettings = Field(default_factory=PlaceSettings, description="how poses become places (the place map, per-place memory)")
    patches: Annotated[PatchSettings | None, FALSE_IS_NONE] = Field(
        default=None,
        description="the rarity map: each view's patches against a grass-only patch memory decide where the blade may run "
        "(the embedder must publish patches); None (false in a file): a decision per frame",
    )
    overgrowth: OvergrowthSettings = Field(
        default_factory=OvergrowthSettings, description="rules that mow rare places now and then so none becomes jungle",
    )

#: The density service's settings a tool's DensitySection does not check: the core's besides
#: ``density``, the service's own (``services/density/settings.py``, kept equal by a test) and every service's.
DensitySection.service_keys = frozenset(DensityCoreSettings.model_fields) - {"density"} | {"state_dir", "queue_size", "capture", "camera", "lawn_axes", "pose"} | SERVICE_KEYS
