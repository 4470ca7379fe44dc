"""Relay backends, chosen by ``type`` (STYLE §5): ``sim`` (default) and ``gpiod`` (libgpiod v2).

A relay is a context manager whose ``set(on)`` drives the output; opening it drives the output
OFF first, and closing drives it OFF before releasing it. Wire the real relay active-high with
a pull-down, so a released or unpowered line means blades off.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field

log = logging.getLogger("biomow.actuator")


class RelayError(RuntimeError):
    """The relay could not be opened or driven."""


class SimRelaySettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: Literal["sim"] = "sim"
    log_file: Path | None = Field(default=None, description="append every switch as 'mono_ns on|off' lines (optional)")


class GpiodRelaySettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: Literal["gpiod"] = "gpiod"
    chip: str = Field(default="/dev/gpiochip0", description="GPIO chip device")
    line: int = Field(ge=0, description="line offset on the chip")
    active_low: bool = False
    consumer: str = "biomow-blade"


RelaySettings = Annotated[Union[SimRelaySettings, GpiodRelaySettings], Field(discriminator="type")]


class Relay:
    """Base: OFF on open and on close; refuses use outside ``with``."""

    def __init__(self) -> None:
        self._state = "new"
        self.on = False

    def __enter__(self) -> Relay:
        if self._state != "new":
            raise RelayError(f"{type(self).__name__} is {self._state}; create a new one")
        self._open()
        self._state = "open"
        self.set(False)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._state == "open":
            try:
                self.set(False)
            finally:
                self._close()
        self._state = "closed"

    def set(self, on: bool) -> None:
        if self._state != "open":
            raise RelayError(f"{type(self).__name__} is {self._state}; use it inside `with`")
        self._write(on)
        self.on = on

    def _open(self) -> None: ...
    def _close(self) -> None: ...
    def _write(self, on: bool) -> None:
        raise NotImplementedError


class SimRelay(Relay):
    """A simulated relay keeping its switch log: ``switches`` = [(mono_ns, on), ...]."""

    def __init__(self, settings: SimRelaySettings) -> None:
        super().__init__()
        self.settings = settings
        self.switches: list[tuple[int, bool]] = []
        self._lock = threading.Lock()
        self._file = None

    def _open(self) -> None:
        if self.settings.log_file is not None:
            self.settings.log_file.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.settings.log_file, "a", buffering=1)

    def _close(self) -> None:
        if self._file is not None:
            self._file.close()

    def _write(self, on: bool) -> None:
        with self._lock:
            if self.switches and self.switches[-1][1] == on:
                return
            t = time.monotonic_ns()
            self.switches.append((t, on))
            if self._file is not None:
                self._file.write(f"{t} {'on' if on else 'off'}\n")


class GpiodRelay(Relay):
    """A relay on a Linux GPIO line through libgpiod v2 (``pip install gpiod``)."""

    def __init__(self, settings: GpiodRelaySettings) -> None:
        super().__init__()
        self.settings = settings
        self._request = None

    def _open(self) -> None:
        try:
            import gpiod
            from gpiod.line import Direction, Value
        except ImportError as exc:
            raise RelayError("the gpiod relay needs libgpiod v2 Python bindings: pip install 'gpiod>=2'") from exc
        s = self.settings
        self._values = (Value.INACTIVE, Value.ACTIVE)
        try:
            self._request = gpiod.request_lines(
                s.chip,
                consumer=s.consumer,
                config={s.line: gpiod.LineSettings(direction=Direction.OUTPUT, active_low=s.active_low, output_value=Value.INACTIVE)},
            )
        except (OSError, ValueError) as exc:
            raise RelayError(f"cannot request GPIO line {s.line} on {s.chip}: {exc}") from exc

    def _close(self) -> None:
        if self._request is not None:
            self._request.release()
            self._request = None

    def _write(self, on: bool) -> None:
        assert self._request is not None
        self._request.set_value(self.settings.line, self._values[on])


def make_relay(settings: SimRelaySettings | GpiodRelaySettings) -> Relay:
    return {"sim": SimRelay, "gpiod": GpiodRelay}[settings.type](settings)
