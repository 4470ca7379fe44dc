"""Relay backends, chosen by ``type`` (STYLE §5): ``sim`` (default) and ``gpiod`` (libgpiod v2).

A relay is a context manager whose ``set(on)`` drives the output; opening it drives the output
OFF first, and closing drives it OFF before releasing it. Wire the real relay active-high with
a pull-down, so a released or unpowered line means blades off.

A frozen process holds a level-driven line where it was, so with ``keepalive_s`` the relay
sits behind a driver that holds it on only while it is pulsed — a retriggerable monostable or a
charge pump (docs/robot-guide.md, "Wiring the relay"): the driver drops the relay
``keepalive_s`` after the last pulse, whatever the actuator's processes are doing. The
actuator's loop pulses at :meth:`Relay.next_pulse_ns` while the relay is on; the simulated relay
models that driver, and can show its output to other processes (``held_file``).
"""

from __future__ import annotations

import logging
import os
import struct
import threading
import time
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field

log = logging.getLogger("biomow.actuator")


class RelayError(RuntimeError):
    """The relay could not be opened or driven."""


#: pulses per ``keepalive_s`` while the relay is on: three may be late before the driver drops it.
PULSES_PER_HOLD = 4
#: the smallest keep-alive hold: the loop must turn PULSES_PER_HOLD times within it.
MIN_KEEPALIVE_S = 0.1
_KEEPALIVE_DOC = (
    "the relay driver holds the relay on only this long after the last keep-alive pulse (a retriggerable "
    "monostable or a charge pump), so a frozen actuator cannot hold it on; the loop pulses "
    f"{PULSES_PER_HOLD} times per hold while on. None: a level-driven relay that holds whatever the line says"
)


class SimRelaySettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: Literal["sim"] = "sim"
    log_file: Path | None = Field(default=None, description="append every switch as 'mono_ns on|off' lines (optional)")
    keepalive_s: float | None = Field(default=0.3, ge=MIN_KEEPALIVE_S, le=5.0, description=_KEEPALIVE_DOC + " (modelled)")
    held_file: Path | None = Field(
        default=None,
        description="the modelled driver's output for other processes to read (read_held_until): 8 bytes, the "
        "CLOCK_MONOTONIC ns until which the relay is held on (0: off), rewritten in place at every pulse",
    )


class GpiodRelaySettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    type: Literal["gpiod"] = "gpiod"
    chip: str = Field(default="/dev/gpiochip0", description="GPIO chip device")
    line: int = Field(ge=0, description="line offset on the chip")
    active_low: bool = False
    consumer: str = "biomow-blade"
    keepalive_s: float | None = Field(
        default=None, ge=MIN_KEEPALIVE_S, le=5.0,
        description=_KEEPALIVE_DOC + "; set it to the driver's hold time when the line drives one: the line then "
        "toggles at every pulse while on and rests low while off",
    )

    def preflight(self) -> None:
        """The chip's device is there (:func:`shared.entrypoint.preflight`: before the router is awaited)."""
        device = Path(self.chip if self.chip.startswith("/") else f"/dev/{self.chip}")
        if not device.exists():
            raise ValueError(f"chip: GPIO chip {device} does not exist; `gpiodetect` lists this board's chips "
                             f"(e.g. --set relay.chip=/dev/gpiochip0), or use --set relay.type=sim")


RelaySettings = Annotated[Union[SimRelaySettings, GpiodRelaySettings], Field(discriminator="type")]


class Relay:
    """Base: OFF on open and on close; refuses use outside ``with``; keep-alive pulses while on."""

    def __init__(self, keepalive_s: float | None = None) -> None:
        self._state = "new"
        self.on = False
        self.keepalive_ns = None if keepalive_s is None else round(keepalive_s * 1e9)
        self.pulse_every_ns = None if self.keepalive_ns is None else self.keepalive_ns // PULSES_PER_HOLD
        self.last_pulse_ns: int | None = None
        self.lapses = 0  # pulses that came after the driver had dropped the relay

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
        was_on, self.on = self.on, on
        if on and not was_on and self.keepalive_ns is not None:
            self.pulse()  # a keep-alive driver turns on at its first pulse
        elif not on:
            self.last_pulse_ns = None

    def pulse(self, now_ns: int | None = None) -> None:
        """Re-trigger the keep-alive driver (nothing for a level relay, or while off)."""
        if self.keepalive_ns is None or not self.on:
            return
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        if self.last_pulse_ns is not None and now_ns - self.last_pulse_ns > self.keepalive_ns:
            self.lapses += 1
        self._pulse(now_ns)
        self.last_pulse_ns = now_ns

    def next_pulse_ns(self) -> int | None:
        """When the loop must pulse again (CLOCK_MONOTONIC ns); None: no pulse needed (off, or a level relay)."""
        if self.pulse_every_ns is None or not self.on or self.last_pulse_ns is None:
            return None
        return self.last_pulse_ns + self.pulse_every_ns

    def _open(self) -> None: ...
    def _close(self) -> None: ...
    def _write(self, on: bool) -> None:
        raise NotImplementedError

    def _pulse(self, now_ns: int) -> None: ...


class SimRelay(Relay):
    """A simulated relay keeping its switch log: ``switches`` = [(mono_ns, on), ...].

    With ``keepalive_s`` it models the keep-alive driver: a pulse that comes later than the hold
    finds the relay already dropped, and the log says so — off at the instant the hold ran out,
    on again at the late pulse (``lapses`` counts them, as for every relay).
    """

    def __init__(self, settings: SimRelaySettings) -> None:
        super().__init__(settings.keepalive_s)
        self.settings = settings
        self.switches: list[tuple[int, bool]] = []
        self._lock = threading.Lock()
        self._file = None
        self._held_fd: int | None = None

    def _open(self) -> None:
        if self.settings.log_file is not None:
            self.settings.log_file.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.settings.log_file, "a", buffering=1)
        if self.settings.held_file is not None:
            self.settings.held_file.parent.mkdir(parents=True, exist_ok=True)
            self._held_fd = os.open(self.settings.held_file, os.O_WRONLY | os.O_CREAT, 0o644)

    def _close(self) -> None:
        if self._file is not None:
            self._file.close()
        if self._held_fd is not None:
            os.close(self._held_fd)
            self._held_fd = None

    def _write(self, on: bool) -> None:
        now = time.monotonic_ns()
        with self._lock:
            if not on and self._lapsed(now):
                self._record(self.last_pulse_ns + self.keepalive_ns, False)  # the driver dropped it then
            elif not (self.switches and self.switches[-1][1] == on):
                self._record(now, on)
            if not on:
                self._hold_until(0)

    def _pulse(self, now_ns: int) -> None:
        with self._lock:
            if self._lapsed(now_ns):
                self._record(self.last_pulse_ns + self.keepalive_ns, False)
                self._record(now_ns, True)
            self._hold_until(now_ns + self.keepalive_ns)

    def _lapsed(self, now_ns: int) -> bool:
        """Whether the driver has dropped a relay the actuator still drives on (the last pulse is too old)."""
        return (self.on and self.keepalive_ns is not None and self.last_pulse_ns is not None
                and now_ns - self.last_pulse_ns > self.keepalive_ns)

    def _record(self, t_ns: int, on: bool) -> None:
        self.switches.append((t_ns, on))
        if self._file is not None:
            self._file.write(f"{t_ns} {'on' if on else 'off'}\n")

    def _hold_until(self, t_ns: int) -> None:
        if self._held_fd is not None:
            os.pwrite(self._held_fd, struct.pack("<q", t_ns), 0)


def read_held_until(path: Path) -> int:
    """A sim relay's ``held_file``: until when (CLOCK_MONOTONIC ns) its driver holds the relay on; 0: off.

    The relay is on at ``now`` exactly while ``now < read_held_until(path)``: a reader in another
    process judges the relay without asking the actuator, frozen or not.
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return 0
    return struct.unpack("<q", data[:8])[0] if len(data) >= 8 else 0


class GpiodRelay(Relay):
    """A relay on a Linux GPIO line through libgpiod v2 (``pip install gpiod``)."""

    def __init__(self, settings: GpiodRelaySettings) -> None:
        super().__init__(settings.keepalive_s)
        self.settings = settings
        self._request = None
        self._level = False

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
        self._level = on
        self._request.set_value(self.settings.line, self._values[on])

    def _pulse(self, now_ns: int) -> None:
        """One edge for the driver: the line toggles at every pulse (a charge pump passes edges, not a level)."""
        assert self._request is not None
        self._level = not self._level
        self._request.set_value(self.settings.line, self._values[self._level])


def make_relay(settings: SimRelaySettings | GpiodRelaySettings) -> Relay:
    return {"sim": SimRelay, "gpiod": GpiodRelay}[settings.type](settings)
