"""Spare spots on the ground, and whether the cutting disc may run: the blade lifts only over them.

A rarity map's spared cells become spots: discs on the ground (a cell's centre and the radius that
holds its corners, ``shared.ground``). With the robot's pose they are placed in the lawn frame and
the disc may run at a blade position exactly when no spot lies within its radius plus a margin;
the margin covers what moves the disc while a decision is on its way and the blade stops:

    margin = speed_max · (latency + relay + spin-down) + step + slack

(``step``: how far the disc moves between two checks, so checking a position also clears the
ground up to the next one). Given the heading as well, the disc's way is known: it moves forward,
so only the ``lead`` (everything above but the slack) is laid ahead of it, along the heading, and
the slack all round — the disc may run closer beside a spot than in front of it. Without a pose a spot keeps its place relative to the robot at
capture (``forward``, ``right``), and the robot is taken to drive straight at a speed between
``speed_min`` and ``speed_max``: the disc is off from the earliest moment the spot can reach it
until the latest it can have passed — a time hold per spot, much shorter than a hold per frame.

Pure: numpy only, times in seconds on the caller's clock.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["PlannerSettings", "SpotPlanner"]


class PlannerSettings(BaseModel):
    """Where the blade may run around spare spots (the actuator's ``spots`` block, and the season's)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    blade_radius_m: float = Field(0.1, gt=0, le=1, description="radius of the cutting disc")
    latency_s: float = Field(0.06, ge=0, le=2, description="camera → blade decision latency to allow for (p99 is ~28 ms)")
    relay_s: float = Field(0.02, ge=0, le=1, description="relay switching time")
    spin_down_s: float = Field(0.0, ge=0, le=10, description="how long the disc still cuts after its motor stops (0 with a blade brake)")
    speed_max_mps: float = Field(0.4, gt=0, le=3, description="fastest the robot drives")
    speed_min_mps: float = Field(0.15, gt=0, le=3, description="slowest it drives while mowing (the no-pose time hold)")
    step_m: float = Field(0.03, ge=0, le=0.5, description="how far the disc moves between two checks")
    slack_m: float = Field(0.02, ge=0, le=0.5, description="pose and calibration error allowed for")
    keep_s: float = Field(1800.0, gt=0, description="a spot is forgotten this long after it was last seen")
    max_spots: int = Field(50_000, ge=1, description="spots kept at most (the oldest go first)")
    merge_m: float = Field(0.01, ge=0, le=0.1, description="spots whose centres fall in one square of this side are one (the widest)")
    max_cut_step_m: float = Field(0.15, gt=0, le=2, description="two poses farther apart than this are a jump, not a cut")
    cut_cell_m: float = Field(
        0.02, ge=0, le=0.2,
        description="the disc's cut ground is kept in squares of this side; a spot on ground cut this session is dropped "
        "(nothing is left there to spare, and freshly cut grass looks rare to a memory of the patrol's) — with a pose that "
        "says its drift, only ground cut as recently as the pose stays within slack_m (CutGround); 0: off",
    )
    heading_lead: bool = Field(
        default=True, description="the disc moves where the robot heads: the lead is laid ahead of it only, the slack all "
        "round (false for a robot that mows in reverse; an offset blade always takes the margin all round)",
    )

    @model_validator(mode="after")
    def _speeds(self) -> PlannerSettings:
        if self.speed_min_mps > self.speed_max_mps:
            raise ValueError(f"speed_min_mps ({self.speed_min_mps}) is above speed_max_mps ({self.speed_max_mps})")
        return self

    @property
    def margin_m(self) -> float:
        """What the disc's radius is grown by around a spot (see the module docstring)."""
        return self.lead_m + self.slack_m

    @property
    def lead_m(self) -> float:
        """How far the disc may move, forward, before a decision taken now has stopped it."""
        return self.speed_max_mps * (self.latency_s + self.relay_s + self.spin_down_s) + self.step_m


class SpotPlanner:
    """The spare spots still ahead, in the lawn frame (with a pose) or relative to the robot (without)."""

    def __init__(self, settings: PlannerSettings | None = None) -> None:
        self.settings = settings or PlannerSettings()
        self.version = 0  # counts the changes to the lawn-frame spots
        self._lawn = np.zeros((0, 4))  # x, y, r, t_seen
        self._ahead = np.zeros((0, 3))  # off from, off until (s), t_seen
        self._fallback = np.zeros((0, 3))  # the same, for spots also placed in the lawn frame
        s = self.settings
        self.cut_ground = CutGround(s.blade_radius_m, s.cut_cell_m, s.max_cut_step_m, s.slack_m)

    def __len__(self) -> int:
        return len(self._lawn) + len(self._ahead) + len(self._fallback)

    @property
    def _lawn(self) -> np.ndarray:
        return self._lawn_rows

    @_lawn.setter
    def _lawn(self, rows: np.ndarray) -> None:
        self._lawn_rows = rows
        self.version += 1  # a consumer's cached clear way (the actuator's) is stale

    def add_lawn(self, spots: np.ndarray, t: float) -> None:
        """Spots (n, 3: x, y, radius metres, lawn frame) seen at ``t``.

        A plant seen in several views gives a spot each time: spots in one ``merge_m`` square
        become the widest of them, seen last at ``t``, so the set grows with the ground spared,
        not with the frames. The rows are kept sorted by square, so a decision's spots merge in
        by binary search (its cost grows with the spots it brings, not with all those kept).
        """
        spots = np.asarray(spots, np.float64).reshape(-1, 3)
        spots = spots[~self.cut_ground.holds(spots[:, :2])]
        rows = np.column_stack([spots, np.full(len(spots), t)])
        m = self.settings.merge_m
        if m <= 0:
            self._lawn = self._bounded(np.concatenate([self._lawn, rows]))
            return
        rows, keys = _merged(rows, m)  # the decision's own spots, one a square
        old_keys = _square_keys(self._lawn, m)
        at = np.searchsorted(old_keys, keys)
        same = (at < len(old_keys)) & (old_keys[np.minimum(at, len(old_keys) - 1)] == keys) if len(old_keys) else np.zeros(len(keys), bool)
        if same.any():
            i, new = at[same], rows[same]
            wider = new[:, 2] >= self._lawn[i, 2]
            self._lawn[i[wider], :3] = new[wider, :3]
            self._lawn[i, 3] = np.maximum(self._lawn[i, 3], new[:, 3])
        self._lawn = self._bounded(np.insert(self._lawn, at[~same], rows[~same], axis=0))

    def add_ahead(self, spots: np.ndarray, t: float, fallback: bool = False) -> None:
        """Spots (n, 3: forward, right, radius metres from the blade centre) captured at ``t``, without a pose.

        Only spots the disc's swath can reach are kept, each as the time window in which it may
        lie under the disc if the robot drives straight on at any speed in [speed_min, speed_max].
        ``fallback``: windows of spots also placed in the lawn frame, which hold only while the
        pose cannot place the disc (see :meth:`clear_ahead`).
        """
        s = self.settings
        spots = np.asarray(spots, np.float64).reshape(-1, 3)
        forward, right, radius = spots.T
        reach = s.blade_radius_m + s.margin_m + radius
        inside = np.abs(right) <= reach
        start = t + np.maximum(forward - reach, 0.0) / s.speed_max_mps
        end = t + np.maximum(forward + reach, 0.0) / s.speed_min_mps
        windows = np.column_stack([start, end, np.full(len(spots), t)])[inside]
        if fallback:
            self._fallback = self._bounded(np.concatenate([self._fallback, windows]))
        else:
            self._ahead = self._bounded(np.concatenate([self._ahead, windows]))

    def cut(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        """The disc ran with the blade on from lawn point ``a`` to ``b``: spots on the ground it swept go."""
        self.cut_ground.cut(a, b)
        if len(self._lawn):
            r = self.settings.blade_radius_m
            xy = self._lawn[:, :2]
            near = np.flatnonzero((xy >= np.minimum(a, b) - r).all(axis=1) & (xy <= np.maximum(a, b) + r).all(axis=1))
            if len(near):
                self._lawn = np.delete(self._lawn, near[self.cut_ground.holds(xy[near])], axis=0)

    def clear_at(self, x: float, y: float, now: float, heading: float | None = None) -> bool:
        """Whether the disc at lawn point (x, y) is clear of every lawn-frame spot (with the margin).

        Args:
            heading: the way the disc moves (radians, the pose's: forward is (cos, sin) in the
                lawn frame). Given, and with ``heading_lead``, the disc's way over the next
                ``lead_m`` is checked, with the slack all round; None: the margin all round. Only
                for a disc that moves where the robot heads (a centred blade: a pivot turns it on the spot).
        """
        return self.clear_lead_m(x, y, now, heading) > self.settings.lead_m

    def clear_lead_m(self, x: float, y: float, now: float, heading: float | None = None) -> float:
        """How far the disc at (x, y) may move before it comes within the slack of a spot: the lead :meth:`clear_at`
        allows is below this (along ``heading``, or all round without one; negative or 0: it is over one now; inf: no
        spot in its way). A consumer whose pose ages lays a longer lead: the disc may have driven on since."""
        self.forget(now)
        if not len(self._lawn):
            return math.inf
        s = self.settings
        dx, dy = self._lawn[:, 0] - x, self._lawn[:, 1] - y
        reach = s.blade_radius_m + s.slack_m + self._lawn[:, 2]  # centre distances at which the disc touches a spot's slack
        if heading is None or not s.heading_lead:
            return float((np.hypot(dx, dy) - reach).min())
        fx, fy = np.cos(heading), np.sin(heading)
        along, side = dx * fx + dy * fy, np.abs(dx * fy - dy * fx)
        ahead = (along > 0) & (side <= reach)  # a way that grazes a spot's slack is not clear of it
        lead = np.full(len(dx), math.inf)
        lead[ahead] = along[ahead] - np.sqrt(reach[ahead] ** 2 - side[ahead] ** 2)  # where the way first comes that near
        lead[np.hypot(dx, dy) <= reach] = 0.0  # already that near
        return float(lead.min())

    def clear_ahead(self, now: float, fallback: bool = False) -> bool:
        """Whether no robot-relative spot's time window holds ``now`` (with ``fallback``, those of lawn spots too)."""
        self.forget(now)
        windows = np.concatenate([self._ahead, self._fallback]) if fallback else self._ahead
        return not bool(((windows[:, 0] <= now) & (now <= windows[:, 1])).any())

    def next_window_s(self, now: float, fallback: bool = False) -> float | None:
        """The next instant after ``now`` at which a time window starts or ends; None: none pending."""
        windows = np.concatenate([self._ahead, self._fallback]) if fallback else self._ahead
        edges = windows[:, :2].ravel()
        later = edges[edges > now]
        return float(later.min()) if len(later) else None

    def forget(self, now: float) -> None:
        """Drop spots seen more than ``keep_s`` ago, and time windows that are over."""
        keep = self.settings.keep_s
        if len(self._lawn) and self._lawn[:, 3].min() < now - keep:
            self._lawn = self._lawn[self._lawn[:, 3] >= now - keep]
        if len(self._ahead):
            self._ahead = self._ahead[self._ahead[:, 1] >= now]
        if len(self._fallback):
            self._fallback = self._fallback[self._fallback[:, 1] >= now]

    def clear(self) -> None:
        self._lawn = np.zeros((0, 4))
        self._ahead = np.zeros((0, 3))
        self._fallback = np.zeros((0, 3))
        self.cut_ground.forget()

    def _bounded(self, rows: np.ndarray) -> np.ndarray:
        """At most ``max_spots`` rows: the ones seen longest ago go (the rest keep their order)."""
        extra = len(rows) - self.settings.max_spots
        if extra <= 0:
            return rows
        oldest = np.argpartition(rows[:, -1], extra - 1)[:extra]
        return np.delete(rows, oldest, axis=0)


def _square_keys(rows: np.ndarray, m: float) -> np.ndarray:
    """(n,) int64: each row's ``m`` square as one sortable number (x square major)."""
    ix = np.floor(rows[:, 0] / m).astype(np.int64)
    iy = np.floor(rows[:, 1] / m).astype(np.int64)
    return (ix << 32) + iy  # a pose is within ±100 km: |iy| < 2^31 squares of 1 mm and more


def _merged(rows: np.ndarray, m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows (n, 4) one a square, the widest of each (seen last at the latest), sorted by square; and their keys."""
    keys = _square_keys(rows, m)
    order = np.lexsort((rows[:, 2], keys))  # per square, the widest last
    rows, keys = rows[order], keys[order]
    ends = np.r_[np.flatnonzero(keys[1:] != keys[:-1]), len(keys) - 1] if len(keys) else np.zeros(0, np.int64)
    starts = np.r_[0, ends[:-1] + 1] if len(keys) else np.zeros(0, np.int64)
    latest = np.maximum.reduceat(rows[:, 3], starts) if len(keys) else np.zeros(0)
    return np.column_stack([rows[ends, :3], latest]), keys[ends]


#: sd → the radius that holds 95 % of a plane normal's mass (√χ²₂(0.95)): a pose error's p95 in the plane
P95_IN_PLANE = 2.45
_BREAK_M = 1.0  # what a refused pose adds to the cut ground's way (the squares keep it in float32)


class CutGround:
    """The ground the disc cut this session, in squares of ``cell_m`` (a square counts when wholly under the disc).

    Kept by whoever knows the pose and the blade: the actuator's planner drops spots on it; the
    season's spot strategy also lets the patch memory learn from it (nothing on cut ground is a
    plant to spare). The density service does not: it does not know where the disc cut.

    Each square keeps the way driven when it was cut. With a dead-reckoned pose (one that says its
    drift, :meth:`drift`) the ground believed cut long ago is other ground in truth — a toy's spot
    dropped there would be run over — so only squares cut within the way over which the pose stays
    true to ``tolerance_m`` (p95) :meth:`holds`; a pose that says nothing of its drift is taken as
    true for the whole session. A pose the consumer refused breaks the track (:meth:`distrust`):
    nothing cut before it holds.
    """

    def __init__(self, blade_radius_m: float, cell_m: float, max_step_m: float, tolerance_m: float = 0.02) -> None:
        self.radius, self.cell_m, self.max_step_m, self.tolerance_m = blade_radius_m, cell_m, max_step_m, tolerance_m
        self._squares = _Squares()
        self.way_m = 0.0  # the disc's way this session, as :meth:`drove` was told
        self.horizon_m = math.inf  # how far back in way a cut square still holds (the latest pose's drift)
        self._since_way_m = 0.0  # nothing cut before this way holds (a refused pose)
        self._broken_at_m: float | None = None  # the way just after the last break

    def drove(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        """The disc moved from lawn point ``a`` to ``b`` (blade on or off): the way that ages the cut ground."""
        self.way_m += math.hypot(b[0] - a[0], b[1] - a[1])

    def drift(self, sd_m: float | None, way_m: float | None) -> None:
        """The latest trusted pose's drift (position sd gathered over its last ``way_m``); None: it says none."""
        self.horizon_m = math.inf if sd_m is None or way_m is None else drift_horizon_m(sd_m, way_m, self.tolerance_m)

    def distrust(self) -> None:
        """A pose was refused: the squares cut so far were placed on a track that now has a hole."""
        if self._broken_at_m is not None and self.way_m <= self._broken_at_m:
            return  # no way since the last break: nothing cut since (a stream of refused poses cannot run the way up)
        self.way_m += _BREAK_M  # the stamps after the break lie clear of those before it, at float32's resolution too
        self._since_way_m, self._broken_at_m = self.way_m - _BREAK_M / 2, self.way_m

    def cut(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        """The disc ran with the blade on from lawn point ``a`` to ``b`` (a jump longer than ``max_step_m`` is no cut)."""
        m, r = self.cell_m, self.radius
        (ax, ay), (bx, by) = a, b
        if m <= 0 or np.hypot(bx - ax, by - ay) > self.max_step_m:
            return  # off, or a pose that jumped (a relocalisation, a gap): where the disc went in between is not known
        xs = np.arange(np.floor((min(ax, bx) - r) / m), np.ceil((max(ax, bx) + r) / m) + 1)
        ys = np.arange(np.floor((min(ay, by) - r) / m), np.ceil((max(ay, by) + r) / m) + 1)
        gx, gy = np.meshgrid(xs, ys)
        centres = np.column_stack([(gx.ravel() + 0.5) * m, (gy.ravel() + 0.5) * m])
        ab = np.array([bx - ax, by - ay])
        t = np.clip(((centres - (ax, ay)) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        inside = np.linalg.norm(centres - ((ax, ay) + t[:, None] * ab), axis=1) <= r - m / 2
        self._squares.mark(gx.ravel()[inside].astype(np.int64), gy.ravel()[inside].astype(np.int64), self.way_m)

    def holds(self, xy: np.ndarray, placed: bool = True) -> np.ndarray:
        """(n,) bool: whether each lawn point (n, 2) lies on cut ground.

        ``placed``: only squares the pose still places there (cut within the drift's horizon and since the last
        refused pose); False: all the disc cut this session, as the pose believed it (a record, not a placement).
        """
        if self.cell_m <= 0:
            return np.zeros(len(xy), bool)
        squares = np.floor(np.asarray(xy, np.float64).reshape(-1, 2) / self.cell_m).astype(np.int64)
        since = max(self._since_way_m, self.way_m - self.horizon_m) if placed else -math.inf
        return self._squares.marked(squares[:, 0], squares[:, 1], since)

    def forget(self) -> None:
        self._squares = _Squares()
        self.way_m, self.horizon_m, self._since_way_m, self._broken_at_m = 0.0, math.inf, 0.0, None


def drift_horizon_m(sd_m: float, way_m: float, tolerance_m: float) -> float:
    """How far back in way a pose that drifted ``sd_m`` (sd) over its last ``way_m`` stays within ``tolerance_m`` at p95.

    A dead-reckoned track's position variance grows with the way (its steps' noise) and with its
    cube (the heading's random walk levering the position): below the figure's way the sd is taken
    to shrink as √way, above it to grow as way^1.5 (the integrator's own growth, docs/odometry.md) —
    each the faster-growing bound on its side.
    """
    if sd_m <= 0:
        return math.inf
    ratio = tolerance_m / (P95_IN_PLANE * sd_m)
    way = max(way_m, 1e-3)
    return way * ratio ** 2 if ratio < 1 else way * ratio ** (2 / 3)


class _Squares:
    """Integer squares (ix, iy) marked with a value (the way at the cut), in tiles of ``TILE`` × ``TILE``, at most ``max_tiles``.

    Memory follows the ground marked, never the coordinates: a pose 100 km off costs one tile, not
    a grid from here to there. Past ``max_tiles`` the tile marked longest ago is forgotten (a spot
    there is then spared again, never cut by mistake).
    """

    TILE = 64

    def __init__(self, max_tiles: int = 4096) -> None:
        self.max_tiles = max_tiles
        self._tiles: dict[tuple[int, int], np.ndarray] = {}  # float32 values, NaN unmarked; insertion order: the newest last

    def __len__(self) -> int:
        return len(self._tiles)

    def mark(self, ix: np.ndarray, iy: np.ndarray, value: float = 0.0) -> None:
        if not len(ix):
            return
        t = self.TILE
        tx, ty = ix // t, iy // t
        for key in set(zip(tx.tolist(), ty.tolist())):
            tile = self._tiles.pop(key, None)
            if tile is None:
                tile = np.full((t, t), np.nan, np.float32)
            inside = (tx == key[0]) & (ty == key[1])
            tile[iy[inside] - key[1] * t, ix[inside] - key[0] * t] = value
            self._tiles[key] = tile  # re-inserted: the newest
        while len(self._tiles) > self.max_tiles:
            del self._tiles[next(iter(self._tiles))]

    def marked(self, ix: np.ndarray, iy: np.ndarray, since: float = -np.inf) -> np.ndarray:
        """(n,) bool: whether each square is marked with a value of at least ``since``."""
        out = np.zeros(len(ix), bool)
        if not self._tiles or not len(ix):
            return out
        t = self.TILE
        tx, ty = ix // t, iy // t
        keys, which = np.unique(np.column_stack([tx, ty]), axis=0, return_inverse=True)
        which = which.ravel()
        for k, key in enumerate(map(tuple, keys.tolist())):
            tile = self._tiles.get(key)
            if tile is not None:
                inside = which == k
                out[inside] = tile[iy[inside] - key[1] * t, ix[inside] - key[0] * t] >= since
        return out
