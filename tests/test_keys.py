import pytest

from shared.keys import Keys


def test_keys_live_under_robot_root():
    keys = Keys("mower-7")
    assert keys.frame == "biomow/mower-7/camera/frame"
    assert keys.embedding == "biomow/mower-7/embedder/embedding"
    assert keys.decision == "biomow/mower-7/density/decision"
    assert keys.blade_state == "biomow/mower-7/blade/state"
    assert keys.heartbeat("camera") == "biomow/mower-7/camera/heartbeat"
    assert keys.alive("density") == "biomow/mower-7/density/alive"
    assert keys.density_stats == "biomow/mower-7/density/stats"
    assert keys.density_control == "biomow/mower-7/density/control"
    assert keys.everything == "biomow/mower-7/**"


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "with space", "$x", "x" * 65])
def test_bad_robot_ids_are_refused(bad):
    with pytest.raises(ValueError, match="robot_id"):
        Keys(bad)


def test_resolve_relative_and_absolute_keys():
    keys = Keys("r1")
    assert keys.resolve("camera/frame") == "biomow/r1/camera/frame"
    assert keys.resolve("/camera/frame/") == "biomow/r1/camera/frame"
    assert keys.resolve("biomow/r2/**") == "biomow/r2/**"
    assert keys.resolve("**") == "biomow/r1/**"
    with pytest.raises(ValueError):
        keys.resolve("  ")
