"""systemd's service notification protocol (sd_notify(3)): READY=1 and WATCHDOG=1 datagrams.

Under a unit with ``Type=notify`` and ``WatchdogSec=``, systemd passes ``NOTIFY_SOCKET`` and
``WATCHDOG_USEC``; a process that stops sending ``WATCHDOG=1`` within that time is killed
(and restarted with ``Restart=on-failure``). Without ``NOTIFY_SOCKET`` every call is a no-op,
so the same code runs on a laptop and under supervisord.
"""

from __future__ import annotations

import logging
import os
import socket
import time

log = logging.getLogger("biomow.sdnotify")


class SystemdNotifier:
    """Sends notifications to ``address`` (a path, or ``@name`` for the abstract namespace)."""

    def __init__(self, address: str | None, watchdog_usec: int | None = None) -> None:
        self.address = None if not address else ("\0" + address[1:] if address.startswith("@") else address)
        # Ping at half the interval, as sd_watchdog_enabled(3) recommends.
        self.every_ns = int(watchdog_usec * 1000 / 2) if watchdog_usec else None
        self._last_ping_ns = 0
        self._sock: socket.socket | None = None

    @classmethod
    def from_env(cls) -> SystemdNotifier:
        usec = os.environ.get("WATCHDOG_USEC", "")
        return cls(os.environ.get("NOTIFY_SOCKET"), int(usec) if usec.isdigit() else None)

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def ready(self) -> None:
        self._send(b"READY=1")

    def next_ping_ns(self) -> int | None:
        """When :meth:`watchdog` will next send a ping (CLOCK_MONOTONIC ns); None without systemd's watchdog.

        A loop that waits no longer than this keeps pings half an interval apart: waiting half an
        interval from *its own* turn can leave almost a whole interval between two pings.
        """
        return None if self.every_ns is None else self._last_ping_ns + self.every_ns

    def watchdog(self, now_ns: int | None = None) -> None:
        """Ping systemd's watchdog, at most every half interval."""
        if self.every_ns is None:
            return
        now = time.monotonic_ns() if now_ns is None else now_ns
        if now - self._last_ping_ns >= self.every_ns:
            self._last_ping_ns = now
            self._send(b"WATCHDOG=1")

    def _send(self, message: bytes) -> None:
        if self.address is None:
            return
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._sock.setblocking(False)
            self._sock.sendto(message, self.address)
        except OSError as exc:  # a missing socket must not stop the service; systemd will notice
            log.warning("sd_notify %s failed: %s", message.decode(), exc)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
