"""What the router refused, counted: zenoh's access control and TLS handshakes, read from zenoh's own log.

zenoh gives a refused client no error (a put the access control drops is silently gone) and
keeps no count of its own. What it does do is log each verdict of its access control at trace
level, and each refused TLS handshake at warn level. zenoh-python writes that log to file
descriptor 1 only, so the router points fd 1 at a pipe, reads it back in a thread, counts what it
refused into the heartbeat (``rejected_acl_<action>``, ``rejected_tls``, all within
``rejected``; egress filtering as ``filtered_acl``) and ``router/stats``, logs a summary at most
every :data:`SUMMARY_S` seconds, and writes on to the real stdout only zenoh's warnings and
errors (at most :data:`PASS_PER_SUMMARY` lines per summary period) and what is not zenoh's.

What zenoh 1.x (1.10) writes, and what each line is here (``access_control.rs``):

- ``<zid> on <subject> is unauthorized to Put (ingress) on <key>``: a message whose key
  expression the router has no cached verdict for (e.g. a ``session.put`` on a full key) —
  one refusal. ``is authorized`` lines are the same for what passed: dropped, uncounted.
- ``Using cached result: <zid> is unauthorized to Put (ingress) on <key>``: a message on a
  key expression the face declared (a publisher's puts, a declared subscriber) — one refusal;
  it names only the zenoh id, whose identity the tap remembers from the face's other lines.
- ``ACL (ingress): caching permissions for `<key>` ...`` followed on the same thread by nine
  ``<zid> on <subject> is (un)authorized to …`` lines (Query, Reply, Put, Delete,
  Declare/Undeclare Subscriber, …, Declare Liveliness Subscriber): zenoh evaluating every action
  on a key expression a face declared (each publisher, subscriber, token, queryable, and a
  session's key prefixes at open), once per face and flow. Nothing was sent or refused: not
  counted (these were the phantom refusals, ~5-7 per declared key).
- ``<zid> on <subject> has an authorization error to …``: denied — one refusal.
- ``<zid> did not match any configured ACL subject``: every message of that face is denied
  without a trace line, so none of them can be counted: logged as a warning.

One verdict line per message holds while each face matches one ACL subject, as
:func:`shared.security.acl.access_control` builds them (one per identity). The pipe is
non-blocking (a reader that falls behind loses log lines, never stalls the router): lost lines
are uncounted refusals.

The tap is process-wide and installed once (zenoh's log can be initialised once per process),
so it is for a router that is its own process (``biomow router``); ``RUST_LOG`` in the
environment replaces its log filter: everything that filter lets through is written (the user
asked for it: uncapped), and refusals are counted only while it keeps the access control at trace.
"""

from __future__ import annotations

import logging
import os
import re
import select
import threading
import time
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from typing import NamedTuple

import zenoh

from shared.metrics import Counters

log = logging.getLogger("biomow.router")

#: zenoh's log filter with the tap: warnings, and the access control's verdicts (trace).
LOG_FILTER = "warn,zenoh::net::routing::interceptor::access_control=trace"
#: how often a summary of refusals is logged (each refusal with ``log_refusals``).
SUMMARY_S = 10.0
#: distinct (identity, action, key) kept for ``router/stats``; further ones are counted only.
MAX_KINDS = 64
#: lines written on to stdout per summary period at most (zenoh's warnings, errors, others); the
#: rest are counted (``log_suppressed``) and named in the summary: a flood of refused handshakes
#: or of zenoh errors cannot fill the disk.
PASS_PER_SUMMARY = 200
#: zenoh ids whose identity is remembered (for ``Using cached result`` lines, which name no subject).
MAX_FACES = 1024
#: the pipe's buffer (Linux ``F_SETPIPE_SZ``): bursts of trace lines while the reader waits for the GIL.
PIPE_BYTES = 1 << 20

ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
#: what zenoh evaluates, in this order, when it caches a key expression's permissions for a face.
CACHE_ORDER = (
    "Query", "Reply", "Put", "Delete", "Declare/Undeclare Subscriber", "Declare/Undeclare Queryable",
    "Declare/Undeclare Liveliness Token", "Liveliness Query", "Declare Liveliness Subscriber",
)
_PASSING_LEVELS = ("WARN", "ERROR")

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_ANSI_BYTES = re.compile(rb"\x1b\[[0-9;]*m")  # zenoh colours its log even into a pipe
#: ``<time> <LEVEL> [<thread name>] [ThreadId(N)] <target>: <message>``
_HEAD = re.compile(r"^\S+\s+(?P<level>TRACE|DEBUG|INFO|WARN|ERROR)\s+(?P<where>.*?)\s*(?P<target>[A-Za-z_]\w*(?:::\w+)*): (?P<msg>.*)$")
_THREAD = re.compile(r"ThreadId\(\d+\)")
_CACHING = re.compile(r"ACL \((?P<flow>ingress|egress)\): caching permissions for `(?P<key>[^`]*)`")
_CACHED = re.compile(r"Using cached result: (?P<zid>\S+) is (?P<verdict>authorized|unauthorized) to (?P<action>.+?) "
                     r"\((?P<flow>ingress|egress)\) on (?P<key>.+)$")
_DECIDED = re.compile(r"(?P<zid>\S+) on (?P<subject>\S+) (?:is (?P<verdict>authorized|unauthorized)|has an authorization error) "
                      r"to (?P<action>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+?)(?:: .*)?$")
_UNMATCHED = re.compile(r"(?P<zid>\S+) did not match any configured ACL subject")
_SUBJECT = re.compile(r"(?:CertCommonName|Username)\((?P<name>[^)]*)\)")
_TLS = re.compile(r"\bacc-\d+\b.*?zenoh_link_tls::unicast: (?P<reason>.*?)(?:\. Hint:.*)?$")
_SOME = re.compile(r"^Some\((?P<key>.*)\)$")  # an undeclaration's key, logged as Option<KeyExpr>


@dataclass(frozen=True)
class Refusal:
    """One message the router refused: who sent it, what it was, on which key; or a refused TLS handshake."""

    identity: str
    action: str
    key: str

    @property
    def counter(self) -> str:
        """Its heartbeat counter: ``rejected_tls`` or ``rejected_acl_<action>`` (``put``, ``query``, ``declare_subscriber``…)."""
        if self.action == "tls":
            return "rejected_tls"
        return "rejected_acl_" + re.sub(r"\W+", "_", self.action.lower()).strip("_")


class Read(NamedTuple):
    """What one line of zenoh's log is: a refusal and its flow (``ingress``, ``egress``, ``tls``), and whether it is written on."""

    refusal: Refusal | None = None
    flow: str | None = None
    passes: bool = False
    warning: str | None = None


@dataclass
class _Caching:
    """A thread in the middle of zenoh caching one key expression's permissions for one face and flow."""

    flow: str
    key: str
    position: int = -1
    subjects: set = field(default_factory=set)


class ZenohLog:
    """Reads zenoh's log line by line, in order (the caching sequences are told apart per thread).

    Args:
        verbose: write on every line zenoh logs (``RUST_LOG`` set: the user asked for them),
            not only warnings and errors.
    """

    def __init__(self, verbose: bool = False) -> None:
        self.verbose = verbose
        self._caching: dict[str, _Caching] = {}
        self._faces: OrderedDict[str, str] = OrderedDict()

    def read(self, line: str) -> Read:
        text = _ANSI.sub("", line)
        head = _HEAD.match(text)
        if head is None:
            return Read(passes=True)  # not zenoh's: a print, a continuation line
        level = head["level"]
        if head["target"] == ACL_TARGET:
            thread = _THREAD.search(head["where"])
            read = self._acl(thread[0] if thread else head["where"], head["msg"])
            return read._replace(passes=self.verbose or (read.refusal is None and level in _PASSING_LEVELS))
        if level == "WARN":
            tls = _TLS.search(text)
            if tls:  # the TLS listener refused a handshake; the warning stays in the log as zenoh wrote it
                return Read(Refusal("?", "tls", tls["reason"]), "tls", passes=True)
        return Read(passes=self.verbose or level in _PASSING_LEVELS)

    def _acl(self, thread: str, msg: str) -> Read:
        caching = _CACHING.match(msg)
        if caching:
            self._caching[thread] = _Caching(caching["flow"], caching["key"])
            return Read()
        cached = _CACHED.match(msg)
        if cached:
            self._caching.pop(thread, None)
            if cached["verdict"] == "authorized":
                return Read()
            key = _SOME.match(cached["key"])
            identity = self._faces.get(cached["zid"], cached["zid"])
            return Read(Refusal(identity, cached["action"], key["key"] if key else cached["key"]), cached["flow"])
        decided = _DECIDED.match(msg)
        if decided:
            subject = _SUBJECT.search(decided["subject"])
            identity = subject["name"] if subject else decided["subject"]
            self._remember(decided["zid"], identity)
            if self._evaluating(thread, decided["flow"], decided["key"], decided["action"], decided["subject"]):
                return Read()
            if decided["verdict"] == "authorized":
                return Read()
            return Read(Refusal(identity, decided["action"], decided["key"]), decided["flow"])
        unmatched = _UNMATCHED.match(msg)
        if unmatched:
            return Read(warning=f"zenoh id {unmatched['zid']} matches no identity of the access control: everything it "
                                "sends is refused, and not counted (zenoh logs no verdict for it)")
        return Read()

    def _evaluating(self, thread: str, flow: str, key: str, action: str, subject: str) -> bool:
        """Whether this verdict is one of a caching sequence's (zenoh evaluating, not a message refused)."""
        caching = self._caching.get(thread)
        if caching is not None and caching.flow == flow and caching.key == key and action in CACHE_ORDER:
            position = CACHE_ORDER.index(action)
            if position > caching.position:
                caching.position, caching.subjects = position, {subject}
                return True
            if position == caching.position and subject not in caching.subjects:  # the next subject, same action
                caching.subjects.add(subject)
                return True
        self._caching.pop(thread, None)
        return False

    def _remember(self, zid: str, identity: str) -> None:
        self._faces[zid] = identity
        self._faces.move_to_end(zid)
        if len(self._faces) > MAX_FACES:
            self._faces.popitem(last=False)


def parse(line: str) -> tuple[Refusal, str] | None:
    """A refusal and its flow from one line of zenoh's log read on its own; None for any other line."""
    read = ZenohLog().read(line)
    return (read.refusal, read.flow) if read.refusal is not None else None


@dataclass
class Tally:
    """Refusals so far: per kind for ``router/stats``, the newest TLS reasons, and what the next summary says."""

    by_kind: Counter = field(default_factory=Counter)
    tls_reasons: deque = field(default_factory=lambda: deque(maxlen=8))
    pending: Counter = field(default_factory=Counter)

    def add(self, refusal: Refusal) -> None:
        if refusal in self.by_kind or len(self.by_kind) < MAX_KINDS:
            self.by_kind[refusal] += 1
        if refusal.action == "tls":
            self.tls_reasons.append(refusal.key)
        self.pending[refusal] += 1


class RefusalTap:
    """Reads zenoh's log back from ``read_fd``, counts refusals into ``counters`` and writes on to ``out_fd`` what passes (module doc).

    Egress refusals (the router holding back a sample from a face not allowed to receive it)
    are routine filtering, counted as ``filtered_acl`` and not as rejections.
    """

    _installed: RefusalTap | None = None
    _lock = threading.Lock()

    def __init__(self, out_fd: int, read_fd: int, verbose: bool = False) -> None:
        self._out, self._read = out_fd, read_fd
        self.counters: Counters | None = None
        self.each = False
        self.tally = Tally()
        self.zenoh_log = ZenohLog(verbose)
        self._tally_lock = threading.Lock()
        self._next_summary = time.monotonic() + SUMMARY_S
        self._passed = 0
        self._suppressed = 0
        self._thread = threading.Thread(target=self._run, name="router-refusals", daemon=True)
        self._thread.start()

    @classmethod
    def install(cls) -> RefusalTap:
        """Point fd 1 at the tap and start zenoh's log with :data:`LOG_FILTER`; once per process."""
        with cls._lock:
            if cls._installed is None:
                read_fd, write_fd = os.pipe()
                try:
                    import fcntl

                    fcntl.fcntl(write_fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_BYTES)
                except OSError:
                    pass  # the system's default (64 KiB), or its pipe-max-size
                out_fd = os.dup(1)
                os.set_blocking(write_fd, False)  # a reader that falls behind loses log lines, never stalls the router
                os.dup2(write_fd, 1)
                os.close(write_fd)
                cls._installed = cls(out_fd, read_fd, verbose=bool(os.environ.get("RUST_LOG")))
                zenoh.init_log_from_env_or(LOG_FILTER)
            return cls._installed

    def attach(self, counters: Counters, each: bool = False) -> None:
        """Count into ``counters`` from now on; ``each``: log every refusal, not a summary every few seconds."""
        self.counters, self.each = counters, each
        with self._tally_lock:
            self.tally = Tally()

    def snapshot(self) -> tuple[dict[Refusal, int], list[str]]:
        with self._tally_lock:
            return dict(self.tally.by_kind), list(self.tally.tls_reasons)

    def join(self, timeout: float) -> None:
        """Wait until the log's writers have closed and every line is read (tests: a pipe of their own)."""
        self._thread.join(timeout)

    def _run(self) -> None:
        rest = b""
        while True:
            ready, _, _ = select.select([self._read], [], [], max(0.0, self._next_summary - time.monotonic()))
            if ready:
                chunk = os.read(self._read, 65536)
                if not chunk:
                    if rest:
                        self._pass([rest] if self._take(rest.decode("utf-8", "replace")) else [])
                    return
                lines = (rest + chunk).split(b"\n")
                rest = lines.pop()
                self._pass([line for line in lines if self._take(line.decode("utf-8", "replace"))])
            self._maybe_summarise()

    def _take(self, line: str) -> bool:
        """Count ``line`` if it is a refusal; True if it is written on."""
        read = self.zenoh_log.read(line)
        if read.warning is not None:
            log.warning("%s", read.warning)
        refusal = read.refusal
        if refusal is None:
            return read.passes
        counters = self.counters
        if counters is not None:
            if read.flow == "egress":
                counters.inc("filtered_acl")
            else:
                counters.inc("rejected")
                counters.inc(refusal.counter)
        if read.flow != "egress":
            with self._tally_lock:
                self.tally.add(refusal)
            if self.each:
                log.warning("refused %s from %s on %s", refusal.action, refusal.identity, refusal.key)
        return read.passes

    def _pass(self, lines: list[bytes]) -> None:
        room = len(lines) if self.zenoh_log.verbose else max(0, PASS_PER_SUMMARY - self._passed)
        if len(lines) > room:
            self._suppressed += len(lines) - room
            if self.counters is not None:
                self.counters.inc("log_suppressed", len(lines) - room)
            lines = lines[:room]
        if lines:
            self._passed += len(lines)
            self._write(b"".join(_ANSI_BYTES.sub(b"", line) + b"\n" for line in lines))  # a log file, not a terminal

    def _maybe_summarise(self) -> None:
        now = time.monotonic()
        if now < self._next_summary:
            return
        self._next_summary = now + SUMMARY_S
        with self._tally_lock:
            pending, self.tally.pending = self.tally.pending, Counter()
        if pending and not self.each:
            top = ", ".join(f"{r.identity} {r.action} {r.key} ×{n}" for r, n in pending.most_common(5))
            log.warning("refused in the last %.0f s (%d in all): %s%s", SUMMARY_S, sum(pending.values()), top,
                        " …" if len(pending) > 5 else "")
        if self._suppressed:
            log.warning("zenoh logged %d more lines in the last %.0f s than the %d written; not written", self._suppressed,
                        SUMMARY_S, PASS_PER_SUMMARY)
        self._passed = self._suppressed = 0

    def _write(self, data: bytes) -> None:
        try:
            os.write(self._out, data)
        except OSError:
            pass
