"""Open once, close once: the lifecycle of a biomow resource (STYLE §3), written once.

A resource is used as ``with Thing(...) as thing:``. Entering it a second time, or after it was
closed, is a bug in the caller, so it is refused with a message that names the resource instead
of quietly opening sockets and threads twice; closing is safe to repeat (``__exit__`` after an
explicit ``close()``, a ``finally`` that closes again).
"""

from __future__ import annotations

from typing import Literal, Self

Phase = Literal["new", "open", "closed"]


class Lifecycle:
    """Base of a resource that opens once and closes once.

    A subclass names itself in ``what`` (e.g. ``"the web server"``), may choose the error in
    ``state_error``, and fills in ``_open`` and ``_close``. When ``_open`` raises, the resource
    counts as closed and ``_close`` is not called: undoing what ``_open`` had started before it
    failed is ``_open``'s own job.
    """

    what = "the resource"
    state_error: type[Exception] = RuntimeError
    _phase: Phase = "new"

    @property
    def phase(self) -> Phase:
        return self._phase

    def __enter__(self) -> Self:
        if self._phase != "new":
            raise self.state_error(f"{self.what} is {self._phase}; create a new one")
        self._phase = "open"
        try:
            self._open()
        except BaseException:
            self._phase = "closed"
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release what ``_open`` took; only the first call after opening does anything."""
        if self._phase != "open":
            return
        self._phase = "closed"
        self._close()

    def _open(self) -> None: ...

    def _close(self) -> None: ...
