"""Safety benchmark: how long the blade stays ON after each kind of failure, beside the deadman.

Every scenario runs the real actuator process (``python -m services.actuator``, watchdog on,
shipped safety settings, in its own process group as supervisord and systemd start it) with a
sim relay whose log file is the relay line and whose keep-alive driver's output is its
``held_file`` (read here, by a process that is not the actuator), a zenoh router,
and the actuator's upstream as real processes: one plays the density service (liveliness
token, heartbeat, a fresh ``mow`` decision every 50 ms), one the embedder (token, heartbeat).
The actuator only sees those, so killing the stand-in is killing the service as far as the
blade is concerned. Blades are turned on, the failure is caused at t0 (CLOCK_MONOTONIC), and
the time to the relay's OFF is read from the relay log or, where the actuator is frozen and
cannot log, from the instant its keep-alive driver let go (same clock).

The baselines, in the same run: a frozen decision loop with the watchdog switched off, which
is how the actuator ran before the watchdog existed, and the whole actuator frozen with a
level-driven relay (no keep-alive), which is how it ran before issue 26.

The spot rows (issue 36) run the actuator with spots on and the shipped pose checks; this
process publishes the robot's pose (20 Hz, 0.3 m/s along +x) and, at t0, a spare decision whose
spot lies 12 cm ahead of the disc's centre (within its reach) — with a trusted pose, with every third pose teleported to (500, 500),
after a flood of spots elsewhere — or one no density makes (radius 1e30 or −0.5, 650 spots),
which is refused and counted; and, in today's mode, poses that stop while the robot drives on at
the planner's top speed toward a spot (:mod:`bench.safety_spots`).

Two modes, every row in each in one run (``--modes``): ``today`` (no pose, the stand-in decides every
50 ms, the 0.5 s deadman) and ``ground`` (issue 34, :mod:`bench.safety_ground`: the actuator with
the ground rule on, a localiser process driving the robot at 0.3 m/s, decisions paced by travel
and the ground floor, each with its view on the lawn), plus the rows only ground mode has.

Run: ``python bench/safety.py [--reps 3] [--modes today,ground] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.actuator.relays import read_held_until  # noqa: E402
from services.actuator.settings import ActuatorSettings  # noqa: E402
from shared.bus import BusSettings, free_tcp_port, open_session  # noqa: E402
from shared.codec import DecodeError, decode, encode  # noqa: E402
from shared.keys import Keys  # noqa: E402
from shared.messages import BladeState, Decision, FrameRef, Heartbeat  # noqa: E402
from shared.procfs import children_of  # noqa: E402
from bench.safety_ground import ACTUATOR as GROUND_ACTUATOR, GroundDensity, ground_scenarios, localise  # noqa: E402
from bench.safety_spots import late_pose_scenarios, spot_scenarios  # noqa: E402

GIVE_UP_S = 5.0
KEYS = Keys()


# -- the upstream stand-ins (run as `python bench/safety.py --play SERVICE --connect EP`) --------
def play(service: str, endpoint: str, ground: bool = False, t0_ns: int = 0) -> None:
    """Be ``service`` on the bus until killed; SIGUSR1 stops the decisions (heartbeat goes on).

    ``ground``: the density decides as in ground mode (:class:`bench.safety_ground.GroundDensity`).
    """
    session = open_session(BusSettings(mode="client", connect=[endpoint], open_timeout_s=10))
    if service == "localiser":
        localise(session, t0_ns)
        return
    deciding = threading.Event()
    deciding.set()
    signal.signal(signal.SIGUSR1, lambda *_: deciding.clear())
    by_ground = GroundDensity(session) if ground and service == "density" else None
    token = session.liveliness().declare_token(KEYS.alive(service))  # noqa: F841 (dropping it undeclares it)
    beat = session.declare_publisher(KEYS.heartbeat(service))
    decisions = session.declare_publisher(KEYS.decision) if service == "density" else None
    seq, next_beat = 0, 0.0
    while True:
        now = time.monotonic()
        if now >= next_beat:
            beat.put(encode(Heartbeat(service=service, robot_id="mower", time_ns=time.time_ns(), uptime_s=now,
                                      state="running", counters={}, queue_depth=0)))
            next_beat = now + 0.1
        if by_ground is not None and deciding.is_set():
            decision = by_ground.decision(seq)
            if decision is not None:
                decisions.put(encode(decision))
                seq += 1
        elif decisions is not None and deciding.is_set():
            ref = FrameRef(robot_id="mower", camera_id="front", seq=seq, capture_ns=time.time_ns(),
                           capture_mono_ns=time.monotonic_ns())
            decisions.put(encode(Decision(frame=ref, stage="mow", density=2.0, tau=1.0, action="mow", reason="bench")))
            seq += 1
        time.sleep(0.05)


# -- the rig ----------------------------------------------------------------------------------
def relay_switches(log: Path) -> list[tuple[int, bool]]:
    if not log.exists():
        return []
    return [(int(t), s == "on") for t, s in (line.split() for line in log.read_text().splitlines() if line)]


class Rig:
    def __init__(self, workdir: Path, endpoint: str, watchdog: bool, heartbeat_limit: int | None = None,
                 keepalive: bool = True, overrides: dict | None = None, ground: bool = False, client=None) -> None:
        self.log = workdir / "relay.log"
        self.held = workdir / "relay.held"
        self.log.unlink(missing_ok=True)
        self.held.unlink(missing_ok=True)
        self.after: list = []  # what a scenario started and close() stops
        self.ground, self.t0 = ground, time.monotonic_ns()  # ground mode: the localiser drives from x = 1 at t0
        self.states: list[tuple[int, BladeState]] = []  # (received, state): the reasons, and whether ground judged
        if client is not None:
            self.after.append(client.declare_subscriber(KEYS.blade_state, self._state).undeclare)
        relay = {"type": "sim", "log_file": str(self.log), "held_file": str(self.held)}
        extra = dict(overrides or {})
        if ground:  # the ground rule on top of whatever spots settings the row has
            extra["spots"] = {**extra.get("spots", {}), **GROUND_ACTUATOR["spots"]}
        settings = ActuatorSettings(
            bus=BusSettings(mode="client", connect=[endpoint], open_timeout_s=10),
            relay=relay if keepalive else {**relay, "keepalive_s": None},
            watchdog={"enabled": watchdog},
            **({"max_payload_bytes": {"heartbeat": heartbeat_limit}} if heartbeat_limit else {}),
            **extra,
        )
        config = workdir / "actuator.json"
        config.write_text(settings.model_dump_json())
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        out = open(workdir / "rig.log", "a")
        quiet = {"cwd": ROOT, "env": env, "stdout": out, "stderr": subprocess.STDOUT}
        # its own process group, as under supervisord: `kill -STOP -PGID` freezes parent and loop together
        self.actuator = subprocess.Popen([sys.executable, "-m", "services.actuator", "--config", str(config)],
                                         start_new_session=True, **quiet)
        me = [sys.executable, str(Path(__file__).resolve()), "--connect", endpoint, "--play"]
        self.density = subprocess.Popen([*me, "density", *(["--ground"] if ground else [])], **quiet)
        self.embedder = subprocess.Popen([*me, "embedder"], **quiet)
        self.localiser = subprocess.Popen([*me, "localiser", "--t0", str(self.t0)], **quiet) if ground else None
        deadline = time.monotonic() + 60
        while not (relay_switches(self.log) and relay_switches(self.log)[-1][1] and self._mowing()):
            if time.monotonic() > deadline:
                self.close()  # leave nothing running behind a failed start
                raise RuntimeError(f"blades never came on:\n{(workdir / 'rig.log').read_text()[-3000:]}")
            time.sleep(0.02)

    def _mowing(self) -> bool:
        """In ground mode, the latest blade state is on and judged by ground (not the 0.5 s rule before a pose is heard)."""
        return not self.ground or bool(self.states and self.states[-1][1].on and self.states[-1][1].ground)

    def _state(self, sample) -> None:
        try:
            self.states.append((time.monotonic_ns(), decode(sample.payload.to_bytes(), BladeState)))
        except DecodeError:
            pass

    def judged(self, t0_ns: int, off_s: float | None) -> tuple[bool | None, str | None, float | None]:
        """Whether the last blade state before ``t0_ns`` was judged by ground, the reason of the first OFF state after
        it, and when (s after ``t0_ns``) the first state not judged by ground came (None: none did)."""
        before = [st for t, st in self.states if t < t0_ns]
        after = [st.reason for t, st in self.states if t >= t0_ns and not st.on]
        ended = next(((t - t0_ns) / 1e9 for t, st in self.states if t >= t0_ns and not st.ground), None)
        return (before[-1].ground if before else None), (after[0] if after and off_s is not None else None), ended

    def loop_pid(self) -> int:
        kids = children_of(self.actuator.pid)
        return kids[0] if kids else self.actuator.pid

    def off_after(self, t0_ns: int) -> float | None:
        """Seconds from ``t0_ns`` to the relay's OFF: a logged switch, or its driver's hold running out."""
        deadline = time.monotonic() + GIVE_UP_S
        while time.monotonic() < deadline:
            # sorted: a pulse that came late logs the driver's earlier drop when it comes
            switches = sorted(relay_switches(self.log))
            offs = [t for t, on in switches if t >= t0_ns and not on]
            held_until = read_held_until(self.held)
            if 0 < held_until < time.monotonic_ns() and held_until >= t0_ns:
                offs.append(held_until)  # the driver let go and nobody pulsed it again
            if offs:
                before = [on for t, on in switches if t < t0_ns]
                return 0.0 if before and not before[-1] else (min(offs) - t0_ns) / 1e9  # 0: already off at t0
            time.sleep(0.005)
        switches = sorted(relay_switches(self.log))
        before = [on for t, on in switches if t < t0_ns]
        if before and not before[-1] and not any(on for t, on in switches if t >= t0_ns):
            return 0.0  # off before t0 and never on again in the window (no OFF after t0 to time)
        return None

    def close(self) -> None:
        for stop in self.after:
            stop()
        try:
            os.killpg(self.actuator.pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
        for proc in (self.density, self.embedder, self.localiser, self.actuator):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
            if proc is not None:
                proc.wait()
        for pid in children_of(self.actuator.pid):
            os.kill(pid, signal.SIGKILL)


def heavy_heartbeat() -> bytes:
    return encode(Heartbeat(service="density", robot_id="mower", time_ns=time.time_ns(), uptime_s=1.0, state="running",
                            counters={f"c{i}": i for i in range(1_000_000)}, queue_depth=0))


def scenarios(client):
    """(name, watchdog on, heartbeat payload limit or None for the default, keep-alive relay, cause(rig) → t0_ns)."""
    heavy = heavy_heartbeat()
    # BLOCK: the default (drop under congestion) may silently drop a payload this large.
    pub = client.declare_publisher(KEYS.heartbeat("density"), congestion_control=zenoh.CongestionControl.BLOCK)

    def stop_deciding(rig):
        t0 = time.monotonic_ns()
        rig.density.send_signal(signal.SIGUSR1)
        return t0

    def kill(attr):
        def cause(rig):
            t0 = time.monotonic_ns()
            getattr(rig, attr).kill()
            return t0
        return cause

    def signal_loop(signum):
        def cause(rig):
            pid = rig.loop_pid()
            t0 = time.monotonic_ns()
            os.kill(pid, signum)
            return t0
        return cause

    def stop_group(rig):
        t0 = time.monotonic_ns()
        os.killpg(rig.actuator.pid, signal.SIGSTOP)
        return t0

    def stop_parent(rig):
        t0 = time.monotonic_ns()
        rig.actuator.send_signal(signal.SIGSTOP)
        return t0

    def slow_payload(rig):
        for _ in range(3):  # ~1.2 s of decoding each, if they were decoded
            pub.put(heavy)
        time.sleep(0.8)  # they have arrived; decisions still flowing
        t0 = time.monotonic_ns()
        rig.density.send_signal(signal.SIGUSR1)
        return t0

    return [
        ("decisions stop (deadman)", True, None, True, stop_deciding),
        ("3 × 13 MB heartbeats, then no decisions", True, None, True, slow_payload),
        ("SIGKILL density", True, None, True, kill("density")),
        ("SIGKILL embedder", True, None, True, kill("embedder")),
        ("SIGKILL actuator decision loop", True, None, True, signal_loop(signal.SIGKILL)),
        ("SIGKILL actuator watchdog parent", True, None, True, kill("actuator")),
        ("SIGSTOP actuator decision loop (frozen)", True, None, True, signal_loop(signal.SIGSTOP)),
        ("SIGSTOP actuator decision loop, level relay (the watchdog alone)", True, None, False, signal_loop(signal.SIGSTOP)),
        ("SIGSTOP actuator watchdog parent (frozen; the loop reports it)", True, None, True, stop_parent),
        ("SIGSTOP the whole actuator (process group; keep-alive driver)", True, None, True, stop_group),
        ("baseline: SIGSTOP actuator, watchdog off, level relay", False, None, False, signal_loop(signal.SIGSTOP)),
        ("baseline: SIGSTOP the whole actuator, level relay (no keep-alive)", True, None, False, stop_group),
        ("baseline: the same with the heartbeat limit raised to 64 MiB", True, 64 * 1024 * 1024, True, slow_payload),
    ]


MODES = ("today", "ground")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=3, help="repetitions per scenario")
    parser.add_argument("--modes", default="today,ground", help="comma-separated: today (no pose), ground (issue 34)")
    parser.add_argument("--out", type=Path, help="write the Markdown table here too")
    parser.add_argument("--only", help="run only the scenarios whose name contains this")
    parser.add_argument("--play", choices=["density", "embedder", "localiser"], help=argparse.SUPPRESS)
    parser.add_argument("--connect", help=argparse.SUPPRESS)
    parser.add_argument("--ground", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--t0", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.play:
        play(args.play, args.connect, args.ground, args.t0)
        return
    modes = [m for m in args.modes.split(",") if m]
    if not modes or set(modes) - set(MODES):
        parser.error(f"--modes takes {', '.join(MODES)}, comma-separated; got {args.modes!r}")
    defaults = ActuatorSettings()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_session(BusSettings(mode="router", listen=[endpoint], connect=[]))
    client = open_session(BusSettings(mode="client", connect=[endpoint], open_timeout_s=10))
    results: dict[str, dict[str, str]] = {}
    spots_on = {"spots": {}}
    every = [(*row, None, MODES) for row in scenarios(client)]
    every += [(n, True, None, True, c, spots_on, MODES) for n, c in spot_scenarios(client)]
    every += [(n, True, None, True, c, spots_on, ("today",)) for n, c in late_pose_scenarios(client)]
    every += [(n, True, None, True, c, None, ("ground",)) for n, c in ground_scenarios()]
    with tempfile.TemporaryDirectory() as tmp:
        for name, watchdog, limit, keepalive, cause, overrides, in_modes in every:
            if args.only and args.only not in name:
                continue
            for mode in (m for m in modes if m in in_modes):
                times, by_ground, reasons, ended = [], [], [], []
                for _ in range(args.reps):
                    rig = Rig(Path(tmp), endpoint, watchdog, limit, keepalive, overrides, ground=mode == "ground", client=client)
                    try:
                        t0 = cause(rig)
                        times.append(rig.off_after(t0))
                        time.sleep(0.05)  # the OFF's blade state on its way
                        judged, reason, out = rig.judged(t0, times[-1])
                        by_ground.append(judged)
                        reasons.append(reason)
                        ended.append(out if times[-1] is None else None)
                    finally:
                        rig.close()
                results.setdefault(name, {})[mode] = cell(times, reasons, by_ground if mode == "ground" else None, ended)
                print(f"{mode:6s} {name:60s} {results[name][mode]}", flush=True)
    client.close()
    router.close()
    s, w = defaults.safety, defaults.watchdog
    write_table(
        f"Settings: deadman_s = {s.deadman_s}, max_age_s = {s.max_age_s}, heartbeat_timeout_s = {s.heartbeat_timeout_s}, "
        f"watchdog.timeout_s = {w.timeout_s}, relay.keepalive_s = {defaults.relay.keepalive_s}; ground mode: spots.ground "
        f"= {ActuatorSettings(**GROUND_ACTUATOR).spots.ground.model_dump(exclude={'sample_m', 'max_views'})}; {args.reps} runs "
        "per row, median (max) from the failure to the relay's OFF (its logged switch, or its keep-alive driver letting go).",
        modes, results, args.out)


def cell(times: list[float | None], reasons: list[str | None] | None = None, by_ground: list[bool | None] | None = None,
         ended: list[float | None] | None = None) -> str:
    """Median (max) of the times to OFF, how often the blade was still on when the bench gave up, the OFF reasons
    the actuator gave (none heard: a frozen actuator) and, in ground mode, how often ground did not judge before t0
    and, where the blade stayed on, when the ground rule gave way to today's."""
    done = [t for t in times if t is not None]
    text = f"{np.median(done) * 1000:.0f} ms (max {max(done) * 1000:.0f})" if done else ""
    if len(done) < len(times):
        text = (text + "; " if text else "") + f"still ON after {GIVE_UP_S:.0f} s in {len(times) - len(done)} of {len(times)}"
    said = sorted({r for r in reasons or () if r is not None})
    if said:
        text += " `" + "`/`".join(said) + "`"
    if by_ground is not None and not all(by_ground):
        text += f"; not judged by ground at t0 in {sum(not g for g in by_ground)} of {len(by_ground)}"
    gave_way = [t for t in ended or () if t is not None]
    if by_ground is not None and gave_way:
        text += f"; on by today's rule from {np.median(gave_way) * 1000:.0f} ms (max {max(gave_way) * 1000:.0f})"
    return text


def write_table(settings: str, modes: list[str], results: dict[str, dict[str, str]], out: Path | None) -> None:
    """Print the Markdown table, a column per mode (and write it to ``out``)."""
    heads = {"today": "today (no pose: 0.5 s deadman)", "ground": "ground rule (pose, views: issue 34)"}
    lines = [settings, "", "| failure at t0 | " + " | ".join(heads[m] for m in modes) + " |", "|---|" + "---|" * len(modes),
             *[f"| {name} | " + " | ".join(row.get(m, "—") for m in modes) + " |" for name, row in results.items()]]
    if out:
        out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
