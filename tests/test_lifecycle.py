"""``shared.lifecycle.Lifecycle``: open once, close once, a failed open counts as closed."""

from __future__ import annotations

import pytest

from shared.lifecycle import Lifecycle


class Door(Lifecycle):
    """Counts its opens and closes; ``jam`` makes ``_open`` fail."""

    what = "the door"

    def __init__(self, jam: bool = False) -> None:
        self.jam = jam
        self.opened = self.closed = 0

    def _open(self) -> None:
        if self.jam:
            raise OSError("jammed")
        self.opened += 1

    def _close(self) -> None:
        self.closed += 1


class DoorError(RuntimeError):
    pass


class NamedErrorDoor(Door):
    state_error = DoorError


def test_opens_and_closes_once():
    door = Door()
    with door as same:
        assert same is door and door.phase == "open" and door.opened == 1
    assert door.phase == "closed" and door.closed == 1
    door.close()
    assert door.closed == 1


def test_close_before_open_does_nothing_and_still_allows_opening():
    door = Door()
    door.close()
    assert door.closed == 0 and door.phase == "new"
    with door:
        assert door.opened == 1


def test_entering_again_while_open_is_refused_with_the_resource_named():
    door = Door()
    with door:
        with pytest.raises(RuntimeError, match="the door is open; create a new one"):
            door.__enter__()
    assert door.opened == 1 and door.closed == 1


def test_entering_after_close_is_refused():
    door = Door()
    with door:
        pass
    with pytest.raises(RuntimeError, match="the door is closed; create a new one"):
        with door:
            pass
    assert door.opened == 1 and door.closed == 1


def test_a_failed_open_counts_as_closed_without_calling_close():
    door = Door(jam=True)
    with pytest.raises(OSError, match="jammed"):
        with door:
            pass
    assert door.phase == "closed" and door.closed == 0
    door.close()
    assert door.closed == 0
    with pytest.raises(RuntimeError, match="the door is closed"):
        door.__enter__()


def test_a_subclass_chooses_its_state_error():
    door = NamedErrorDoor()
    with door:
        with pytest.raises(DoorError, match="is open"):
            door.__enter__()
