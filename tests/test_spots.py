"""The spot planner (shared.spots): the disc never cuts a spot known in time, and lifts only near spots.

Property tests on random paths and maps: a path of straight legs and turns sampled every ``step_m``,
spots appearing along it some time before the disc reaches them; the blade at each sample is the
planner's word there, and the disc's sweep from that sample to the next must miss every spot
that was known when the sample was judged.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared.spots import P95_IN_PLANE, CutGround, PlannerSettings, SpotPlanner, drift_horizon_m

PLANNER = PlannerSettings(blade_radius_m=0.1, latency_s=0.0, relay_s=0.0, slack_m=0.0, step_m=0.03, keep_s=1e6)


def path(seed: int, n: int = 400, step: float = 0.03) -> np.ndarray:
    """(n, 2) blade centres: legs of random length with random turns, ``step`` apart."""
    rng = np.random.default_rng(seed)
    heading, p, out = 0.0, np.zeros(2), []
    while len(out) < n:
        for _ in range(int(rng.integers(5, 60))):
            out.append(p.copy())
            p = p + step * np.array([math.cos(heading), math.sin(heading)])
        heading += float(rng.uniform(-2.5, 2.5))
    return np.array(out[:n])


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points ``p`` (m, 2) to the segment a–b."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), spots=st.integers(1, 40), lead=st.integers(1, 20), heading=st.booleans())
def test_the_disc_never_cuts_a_spot_known_in_time(seed, spots, lead, heading):
    """Spots near the path appear ``lead`` samples before the first sample that comes near them.

    With ``heading`` the planner is told where the robot heads (it turns on the spot, then drives
    on), and lays the lead ahead of the disc only.
    """
    centres = path(seed)
    rng = np.random.default_rng(seed + 1)
    where = centres[rng.integers(0, len(centres), spots)] + rng.normal(0, 0.08, (spots, 2))
    radius = rng.uniform(0.005, 0.03, spots)
    reach = np.linalg.norm(centres[:, None, :] - where[None], axis=2) - radius
    first = np.argmax(reach <= PLANNER.blade_radius_m + PLANNER.margin_m, axis=0)
    known_at = np.maximum(first - lead, 0)
    planner = SpotPlanner(PLANNER)
    for i in range(len(centres) - 1):
        fresh = known_at == i
        if fresh.any():
            planner.add_lawn(np.column_stack([where[fresh], radius[fresh]]), t=float(i))
        way = centres[i + 1] - centres[i]
        if planner.clear_at(*centres[i], now=float(i), heading=math.atan2(way[1], way[0]) if heading else None):
            known = known_at <= i
            gap = segment_distance(where[known], centres[i], centres[i + 1]) - radius[known]
            assert (gap > PLANNER.blade_radius_m).all(), f"the disc cut a known spot between samples {i} and {i + 1}"


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_without_spots_nearby_the_blade_runs(seed):
    """Spots far from the path lift nothing: the blade is on at every sample."""
    centres = path(seed)
    planner = SpotPlanner(PLANNER)
    far = centres + np.array([[100.0, 100.0]])
    planner.add_lawn(np.column_stack([far[::10], np.full(len(far[::10]), 0.02)]), t=0.0)
    assert all(planner.clear_at(*c, now=1.0) for c in centres)


def test_with_the_heading_the_disc_runs_closer_beside_a_spot_than_in_front_of_it():
    planner = SpotPlanner(PlannerSettings(blade_radius_m=0.1, latency_s=0.0, relay_s=0.0, step_m=0.03, slack_m=0.01))
    planner.add_lawn(np.array([[0.0, 0.0, 0.01]]), t=0.0)
    beside, behind, before = (0.0, 0.125), (-0.125, 0.0), (0.125, 0.0)  # 12.5 cm from the spot's centre, heading +x
    assert planner.clear_at(*beside, now=0.0, heading=0.0)  # 11.5 cm > 10 + 1 slack
    assert planner.clear_at(*before, now=0.0, heading=0.0)  # moving away from it
    assert not planner.clear_at(*behind, now=0.0, heading=0.0)  # within the lead of 3 cm ahead
    assert not planner.clear_at(*beside, now=0.0)  # no heading: the 4 cm margin all round
    reverse = SpotPlanner(planner.settings.model_copy(update={"heading_lead": False}))  # a robot that mows in reverse
    reverse.add_lawn(np.array([[0.0, 0.0, 0.01]]), t=0.0)
    assert not reverse.clear_at(*beside, now=0.0, heading=0.0)  # the heading is not trusted: the margin all round


def test_a_spot_outside_the_swath_lifts_nothing_and_one_in_it_is_a_time_window():
    """Without a pose: a spot 0.5 m ahead is under the disc between the fastest and slowest arrival."""
    s = PlannerSettings(blade_radius_m=0.1, speed_min_mps=0.2, speed_max_mps=0.4, latency_s=0, relay_s=0, step_m=0, slack_m=0)
    planner = SpotPlanner(s)
    planner.add_ahead(np.array([[0.5, 0.0, 0.02], [0.5, 0.5, 0.02]]), t=10.0)  # ahead; and well to the right
    reach = 0.1 + 0.02
    assert planner.clear_ahead(10.0 + (0.5 - reach) / 0.4 - 0.01)
    assert not planner.clear_ahead(10.0 + (0.5 - reach) / 0.4 + 0.01)
    assert not planner.clear_ahead(10.0 + (0.5 + reach) / 0.2 - 0.01)
    assert planner.clear_ahead(10.0 + (0.5 + reach) / 0.2 + 0.01)
    assert len(planner) == 0  # the window is over, and the spot to the right was never kept


def test_the_margin_grows_with_speed_and_every_delay():
    slow = PlannerSettings(speed_max_mps=0.2, latency_s=0.05, relay_s=0.02, spin_down_s=0.0)
    fast = slow.model_copy(update={"speed_max_mps": 0.6})
    braked = fast.model_copy(update={"spin_down_s": 0.5})
    assert slow.margin_m < fast.margin_m < braked.margin_m
    assert math.isclose(fast.margin_m - slow.margin_m, 0.4 * 0.07)


def test_old_spots_are_forgotten():
    planner = SpotPlanner(PlannerSettings(keep_s=5))
    planner.add_lawn(np.array([[0.0, 0.0, 0.02]]), t=0.0)
    assert not planner.clear_at(0.0, 0.0, now=4.0)
    assert planner.clear_at(0.0, 0.0, now=6.0)


def test_a_plant_seen_in_many_views_is_one_spot_and_stays_as_long_as_it_is_seen():
    planner = SpotPlanner(PlannerSettings(keep_s=5, merge_m=0.01))
    for t in range(20):  # the same plant, a millimetre off each time, seen once a second
        planner.add_lawn(np.array([[1.0 + 0.0002 * t, 2.0, 0.02]]), t=float(t))
        planner.add_lawn(np.array([[3.0, 3.0, 0.02]]), t=0.0) if t == 0 else None
    assert len(planner) == 2
    assert not planner.clear_at(1.0, 2.0, now=22.0)  # last seen at 19: still kept
    assert planner.clear_at(3.0, 3.0, now=22.0)  # seen only at 0: forgotten


def test_a_spot_on_ground_the_disc_already_cut_is_dropped():
    """Nothing is left to spare on cut ground, and fresh stubble looks rare to a memory of the patrol's."""
    planner = SpotPlanner(PlannerSettings(cut_cell_m=0.02))
    for x in np.arange(0.0, 1.0, 0.03):  # poses 3 cm apart, the blade on
        planner.cut((float(x), 0.0), (float(x) + 0.03, 0.0))
    planner.add_lawn(np.array([[0.5, 0.0, 0.01], [0.5, 0.5, 0.01]]), t=0.0)
    assert len(planner) == 1
    assert planner.clear_at(0.5, 0.35, now=0.0) is False  # the one off the cut strip still lifts the blade near it
    planner.add_lawn(np.array([[2.0, 0.0, 0.01]]), t=0.0)
    planner.cut((1.95, 0.0), (2.05, 0.0))  # cut over later (a spot known too late): gone too
    assert len(planner) == 1
    planner.cut((3.0, 0.0), (3.5, 0.0))  # a pose that jumped half a metre: not known to be cut
    assert not planner.cut_ground.holds(np.array([[3.25, 0.0]]))[0]


def _cut_strip(ground: CutGround, x0: float, x1: float) -> None:
    """The disc drives from x0 to x1 along y = 0 with the blade on, poses 3 cm apart."""
    for x in np.arange(x0, x1, 0.03):
        ground.drove((float(x), 0.0), (float(x) + 0.03, 0.0))
        ground.cut((float(x), 0.0), (float(x) + 0.03, 0.0))


def test_ground_cut_by_a_drifting_pose_holds_only_as_far_back_as_the_pose_stays_true():
    """A visual pose 0.9 m off by the session's end placed the ground it believed cut on a toy's spot (issue 32):
    a pose that says its drift keeps its cut ground only as far back in way as it stays within the slack."""
    ground = CutGround(0.1, 0.02, 0.15, tolerance_m=0.02)
    _cut_strip(ground, 0.0, 1.0)
    ground.drift(0.0055, 0.4)  # the visual pose's median drift on the season's default look
    horizon = ground.horizon_m
    assert 0.4 < horizon < 2.0
    near, far = np.array([[0.95, 0.0]]), np.array([[0.05, 0.0]])  # cut last, and a metre of way ago
    assert ground.holds(near)[0] and not ground.holds(far)[0]
    assert ground.holds(far, placed=False)[0]  # still a record of what the disc cut, as the pose believed it
    ground.drift(None, None)  # a localiser that says no drift (RTK, the sim's truth): the whole session holds
    assert ground.holds(far)[0]
    ground.drift(0.0055, 0.4)
    for x in np.arange(1.0, 1.0 + horizon, 0.03):  # driving on, the blade off, ages the strip out
        ground.drove((float(x), 0.5), (float(x) + 0.03, 0.5))
    assert not ground.holds(near)[0]


def test_a_refused_pose_breaks_the_cut_grounds_track():
    ground = CutGround(0.1, 0.02, 0.15)
    _cut_strip(ground, 0.0, 0.5)
    ground.distrust()
    assert not ground.holds(np.array([[0.45, 0.0]]))[0]
    _cut_strip(ground, 0.5, 1.0)  # cut after the pose came back: holds
    assert ground.holds(np.array([[0.9, 0.0]]))[0] and not ground.holds(np.array([[0.3, 0.0]]))[0]


@pytest.mark.parametrize("sd, way", [(0.001, 0.4), (0.0055, 0.4), (0.0082, 0.4), (0.02, 0.6), (0.004, 0.05)])
def test_the_drift_horizon_is_where_the_pose_error_reaches_the_tolerance_at_p95(sd, way):
    """Below the figure's way the sd shrinks as √way at most, above it grows as way^1.5 (the heading's random walk)."""
    horizon = drift_horizon_m(sd, way, 0.02)
    grown = sd * ((horizon / way) ** 0.5 if horizon <= way else (horizon / way) ** 1.5)
    assert P95_IN_PLANE * grown == pytest.approx(0.02, rel=1e-9)
    assert drift_horizon_m(0.0, way, 0.02) == math.inf
    assert drift_horizon_m(sd * 2, way, 0.02) < horizon  # a pose less sure keeps less


def test_a_flood_of_refused_poses_does_not_run_the_way_up():
    """Each break adds a metre of way (so stamps after it lie clear of those before, in float32): only after driving."""
    ground = CutGround(0.1, 0.02, 0.15)
    _cut_strip(ground, 0.0, 0.3)
    ground.distrust()
    way = ground.way_m
    for _ in range(10_000):  # a stranger's refused poses, nothing driven in between
        ground.distrust()
    assert ground.way_m == way
    assert not ground.holds(np.array([[0.15, 0.0]]))[0]


def test_the_clear_way_is_the_old_check_and_a_way_that_grazes_a_spot_is_not_clear():
    """clear_at is clear_lead_m against lead_m: the same verdict as sampling the disc's way, tangency included."""
    s = PlannerSettings(blade_radius_m=0.1, slack_m=0.02, merge_m=0.0)
    reach = s.blade_radius_m + s.slack_m + 0.02
    graze = SpotPlanner(s)
    graze.add_lawn(np.array([[0.03, reach, 0.02]]), t=0.0)  # the way along +x passes exactly at its slack
    assert not graze.clear_at(0.0, 0.0, now=0.0, heading=0.0)
    rng = np.random.default_rng(5)
    for _ in range(300):
        planner = SpotPlanner(s)
        spots = np.column_stack([rng.uniform(-0.4, 0.4, 3), rng.uniform(-0.4, 0.4, 3), rng.uniform(0.005, 0.03, 3)])
        planner.add_lawn(spots, t=0.0)
        heading = float(rng.uniform(-math.pi, math.pi))
        along = np.linspace(0.0, s.lead_m, 2001)  # the disc's way, every 0.03 mm
        way = np.column_stack([along * math.cos(heading), along * math.sin(heading)])
        gaps = np.hypot(way[:, None, 0] - spots[None, :, 0], way[:, None, 1] - spots[None, :, 1]) - spots[None, :, 2]
        sampled = bool(gaps.min() > s.blade_radius_m + s.slack_m + 1e-4)
        if abs(gaps.min() - s.blade_radius_m - s.slack_m) > 2e-4:  # away from the edge the sampling can miss
            assert planner.clear_at(0.0, 0.0, now=0.0, heading=heading) == sampled
