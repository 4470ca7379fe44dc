"""One demo run: start the processes, follow the camera to its last frame, collect what was seen."""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

from pathlib import Path

from shared.bus import BusError, BusSettings, open_session
from shared.entrypoint import progress_bar
from shared.keys import Keys
from shared.launcher import START_ORDER, ProcessGroup
from shared.messages import DensityStats, Heartbeat

from services.tools.demo.options import DemoOptions
from services.tools.demo.watch import DecisionCounts, Watch, ask_density_stats, wait_alive

#: The robot's start order, with the camera held back to the end: it begins its lawn the moment
#: it runs, so everything that consumes its frames (the recorder too) must be up before.
PIPELINE = tuple(s for s in START_ORDER if s not in {"router", "camera"})


class DemoError(RuntimeError):
    """The run cannot give results: the bus, a service or the camera failed (the message says where)."""


@dataclass(frozen=True)
class Observed:
    """What the demo saw on the bus by the end of a successful run."""

    decisions: DecisionCounts
    beats: dict[str, Heartbeat]  # latest heartbeat by service name
    density: DensityStats | None  # None: the density service did not answer


def prepare_out(options: DemoOptions) -> None:
    """Create ``--out`` and remove last run's results, so a failed run leaves none to mistake for its own.

    The density's state goes too: every demo is one session from a fresh patrol, not a
    continuation of the last run's bank.
    """
    options.out.mkdir(parents=True, exist_ok=True)
    for stale in ("map.png", "places.png", "metrics.json", "lawn.json"):
        (options.out / stale).unlink(missing_ok=True)
    shutil.rmtree(options.out / "state", ignore_errors=True)


def run(options: DemoOptions, endpoint: str, overrides: dict[str, list[str]], stop: threading.Event) -> Observed:
    """Run the pipeline on ``endpoint`` until the camera has sent its last frame (or ``stop``).

    Raises:
        DemoError: the bus did not open, a service did not come up, or the camera did not end
            cleanly with its lawn.json written.
    """
    keys = Keys()
    with ProcessGroup(endpoint, log_dir=options.logs) as group:
        group.start("router")
        try:
            session = open_session(BusSettings(connect=[endpoint], open_timeout_s=30), stop)
        except BusError as exc:
            raise DemoError(str(exc)) from None
        try:
            watch = Watch(session, keys)
            for name in PIPELINE:
                group.start(name, *overrides[name])
            missing = wait_alive(session, keys, PIPELINE, stop, failed=lambda: bool(group.exited()))
            if missing and group.exited():
                raise DemoError(f"a service failed to start: {_why(group.exited(), options.logs)}")
            if missing:
                raise DemoError(f"{sorted(missing)} did not come up (logs in {options.logs})")
            camera = group.start("camera", *overrides["camera"])
            _follow(camera, group, watch, options, stop)
            time.sleep(0.5)  # the last heartbeats and decisions still in flight
            density = ask_density_stats(session, keys)
            beats = dict(watch.beats)
        finally:
            session.close()
    if camera.returncode != 0 or not (options.out / "lawn.json").exists():
        why = last_error(options.logs / "camera.log", "camera") or "no lawn.json written"
        raise DemoError(f"the camera ended with code {camera.returncode}: {why} (logs in {options.logs})")
    return Observed(decisions=watch.decisions, beats=beats, density=density)


def last_error(log: Path, name: str) -> str | None:
    """The line of a child's log that says why it ended: its own ``biomow NAME:`` line, else the last error."""
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return None
    own = [line for line in lines if line.startswith(f"biomow {name}:")]
    errors = [line for line in lines if " ERROR " in line or "Error:" in line]
    return (own or errors or lines[-1:] or [None])[-1]


def _why(exited: dict[str, int], logs: Path) -> str:
    """Each ended service with its exit code and its log's reason."""
    parts = []
    for name, code in sorted(exited.items()):
        line = last_error(logs / f"{name}.log", name)
        parts.append(f"{name} (exit code {code}): {line}" if line else f"{name} (exit code {code})")
    return "; ".join(parts) + f" (logs in {logs})"


def bar_title(options: DemoOptions) -> str:
    """What the run's progress bar starts as: its total is patrol and mowing frames, so it names both."""
    return f"{options.patrol} patrol + {options.mow} mowing"


def _follow(camera: subprocess.Popen, group: ProcessGroup, watch: Watch, options: DemoOptions, stop: threading.Event) -> None:
    """A progress bar over the decided frames until the camera exits, a service dies, or ``stop``."""
    with progress_bar(options.frames, bar_title(options), "frame", off=not options.progress, mininterval=1.0) as bar:
        while camera.poll() is None and not stop.is_set():
            done = watch.frames_done
            bar.set_description("mowing" if watch.stage == "mow" else "patrol")  # the density's stage, not the plan
            if done > bar.n:
                bar.update(done - bar.n)
            if died := {n: c for n, c in group.exited().items() if n != "camera"}:
                print(f"\nbiomow demo: a service died: {_why(died, options.logs)}", file=sys.stderr)
                break
            stop.wait(0.2)
        bar.update(max(0, watch.frames_done - bar.n))
