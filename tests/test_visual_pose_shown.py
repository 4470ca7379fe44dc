"""Where people see the visual pose (issue 32 item 6): ``biomow tap localisation/pose`` and the live page say its source and quality."""

from __future__ import annotations

from services.tools.tap.__main__ import describe
from services.tools.web.rows import pose_row
from shared.codec import encode
from shared.messages import Pose

VISUAL = Pose(robot_id="mower", seq=7, time_ns=1, mono_ns=2, x=1.25, y=-0.5, heading=0.1, source="visual",
              covariance=(1e-4, 3e-4, 2e-5), quality=0.93, drift_sd_m=0.004, drift_way_m=0.52)


def test_tap_prints_the_source_quality_and_covariance_in_short():
    line = describe("biomow/mower/localisation/pose", encode(VISUAL))
    assert "biomow.Pose v2" in line and "source=visual" in line and "quality=0.93" in line
    assert "covariance=(0.0001,0.0003,2e-05)" in line and "drift_sd_m=0.004" in line


def test_the_pages_pose_row_carries_quality_sd_and_drift():
    row = pose_row(VISUAL, age=0.1, stale=1.0)
    assert row["source"] == "visual" and row["quality"] == 0.93 and row["live"]
    assert row["sd_m"] == (1e-4 + 3e-4) ** 0.5 and (row["drift_sd_m"], row["drift_way_m"]) == (0.004, 0.52)
    plain = pose_row(Pose(robot_id="mower", seq=0, time_ns=1, mono_ns=2, x=0.0, y=0.0, heading=0.0), age=2.0, stale=1.0)
    assert plain["quality"] is plain["sd_m"] is plain["drift_sd_m"] is None and not plain["live"]
