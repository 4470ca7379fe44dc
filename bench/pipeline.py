"""Pipeline benchmark: CPU per frame, per metre and per second, memory and camera→blade latency of the real process set.

Starts router, actuator, density, embedder, camera (synthetic source) and recorder as real
processes (``python -m services.<name>`` through :class:`shared.launcher.ProcessGroup`) on a
private loopback router, with the shipped settings files of ``configs/`` and a short patrol, so
the density service reaches the mow stage quickly. Once decisions are in the mow stage, it
measures over a window:

- CPU per frame: utime + stime (+ the reaped children's) of each service's whole process tree
  from ``/proc/<pid>/stat`` (the actuator is a watchdog parent and its decision-loop child),
  divided by the frames the camera published in the window (its heartbeat's ``processed``);
- CPU per metre and per second (issue 22): the same CPU over the metres driven in the window (the
  camera's ``travelled_m``, camera/stats) and over the window (% of a core); the synthetic robot
  drives in real time, each row at one ``--speed`` and ``--capture`` (travel and clock side by side
  in one run). The standing run parks it with the density in patrol (blade off);
- RSS: ``VmRSS`` of each tree at the end of the window;
- camera→blade latency: the actuator's own figure (decision arrival minus the frame's capture,
  CLOCK_MONOTONIC), read from every ``blade/state`` it sends (it answers every decision) in the
  window, so the percentiles cover exactly the window — its heartbeat's window spans the last
  1000 decisions, patrol and start-up included.

Each pipeline run is repeated with 0, 1 and 2 busy-loop processes (``python -c 'while True:
pass'``) competing for the cores, each run on a fresh process set. The idle run starts every
service but the camera and reports each one's CPU as % of a core.

``--backbone plantnet-resnet50`` times the paper's ResNet50 structure with random weights,
written in the Pl@ntNet-300K checkpoint layout to a temporary file (timing only).

Before and after, side by side in one run: ``--baseline DIR`` runs every row twice, once with
the services' code from DIR (a checkout of the old revision, e.g. ``git worktree add DIR REV``,
with its own configs/) and once from this tree, back to back, so a change is measured against
its reference under the same load. ``--priority both`` runs each row also with the niceness the
shipped systemd units give each service (``Nice=`` in deploy/systemd, applied with ``nice``);
the busy loops stay at niceness 0, as navigation would on the robot. ``--path`` runs each row on
each decision path of ``PATHS`` (shipped, ground: with the actuator's ground rule, noground: without it, frame: per
frame, no pose); a speed above the planner's ``speed_max_mps`` raises it to 4/3 of the speed (a robot configured for its speed). ``--frame 1920x1080`` sets
the synthetic camera's frame size (the shipped 455x256 needs no resize in the embedder).

Run: ``python bench/pipeline.py [--fps 10] [--window 20] [--baseline DIR] [--out FILE]``; the tables in
docs/bench-pipeline.md come from such runs, with the profile and the reading around them.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from shared.bus import BusSettings, free_tcp_port, open_session  # noqa: E402
from shared.codec import decode  # noqa: E402
from shared.keys import Keys  # noqa: E402
from shared.messages import Stats  # noqa: E402
from shared.launcher import START_ORDER, ProcessGroup, service_env  # noqa: E402
from bench.pipeline_table import markdown  # noqa: E402
from bench.pipeline_trees import fitted_max, old_odometry_limit  # noqa: E402
from bench.pipeline_watch import Watch  # noqa: E402
from shared.procfs import niceness, tree_cpu_s, tree_rss_mib  # noqa: E402

KEYS = Keys()
SERVICES = START_ORDER  # router, actuator, density, embedder, camera, recorder
BUSY_LOOP = [sys.executable, "-c", "while True: pass"]
# --path: each decision path's --set overrides per service, on top of the shipped configs/
PATHS: dict[str, dict[str, list[str]]] = {
    "shipped": {}, "ground": {"actuator": ["spots.ground={}"]},  # the ground rule with its defaults (docs/safety.md; shipped since
    "noground": {"actuator": ["spots.ground=null"]},               # 2026-12-24: ground adds it to an older tree, noground takes it away)
    "frame": {"embedder": ["view=centre-crop", "patches=false"], "density": ["patches=false"], "actuator": ["spots=null"],
              "camera": ["publish_pose=off"]},
    # the camera (its visual pose and frames) at 5 Hz, the planner's step for the disc's move between two poses at its
    # speed_max_mps (0.4 m/s × 0.2 s): the pose stream's fan-out halved (issue 34 item 3)
    "5hz": {"camera": ["fps=5"], "actuator": ["spots.planner.step_m=0.08"]},
}


class BenchError(RuntimeError):
    """A run cannot give results (a service died or never reached the mow stage); says where the logs are."""


# -- which code, which priority -------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    """The code a row runs (``tree``: a checkout holding services/, shared/ and configs/) and its priorities."""

    code: str  # "baseline" or "current"
    tree: Path
    nice: dict[str, int] = field(default_factory=dict)  # service → niceness; empty: all at 0

    @property
    def priority(self) -> str:
        return "deploy" if self.nice else "default"


def deploy_niceness(tree: Path = ROOT) -> dict[str, int]:
    """``Nice=`` of each service's shipped systemd unit (deploy/systemd/biomow-<service>.service); 0 if unset."""
    nice = {}
    for name in SERVICES:
        unit = tree / "deploy" / "systemd" / f"biomow-{name}.service"
        found = re.search(r"^Nice=(-?\d+)\s*$", unit.read_text(), re.MULTILINE) if unit.exists() else None
        nice[name] = int(found.group(1)) if found else 0
    return nice


class TreeGroup(ProcessGroup):
    """A :class:`ProcessGroup` whose children run the code of ``tree``, each at its niceness."""

    def __init__(self, endpoint: str, log_dir: Path, tree: Path, nice: dict[str, int]) -> None:
        super().__init__(endpoint, log_dir=log_dir)
        self.tree, self.nice = tree, nice

    def start(self, name: str, *args: str, env=None, capture: bool = False) -> subprocess.Popen:
        assert self.log_dir is not None and not capture
        self.log_dir.mkdir(parents=True, exist_ok=True)
        out = open(self.log_dir / f"{name}.log", "w")
        self._logs.append(out)
        nice = self.nice.get(name, 0)
        prefix = ["nice", "-n", str(nice)] if nice else []
        # cwd puts the tree first on sys.path for `python -m`; the environment points at the bus.
        proc = subprocess.Popen([*prefix, sys.executable, "-m", f"services.{name}", *args],
            cwd=self.tree, env=service_env(name, self.endpoint, self.robot_id, base={**os.environ, **(env or {})}),
            stdout=out, stderr=subprocess.STDOUT,
        )
        self.procs[name] = proc
        return proc

    def check_niceness(self) -> None:
        """Every process runs at its niceness (``nice`` only warns when it may not set it)."""
        for name, proc in self.procs.items():
            wanted = self.nice.get(name, 0)
            if niceness(proc.pid) not in (wanted, None):
                raise BenchError(f"{name} runs at niceness {niceness(proc.pid)}, not {wanted} (negative values need "
                                 "root or CAP_SYS_NICE); run as root or use --priority default")


# -- one run --------------------------------------------------------------------------------------
@dataclass
class Result:
    """One window: CPU seconds and RSS per service, frames, metres driven, and the blade's latencies."""

    label: str
    backbone: str
    competitors: int
    window_s: float
    kind: str = "driving"  # or idle (no camera), standing (parked, blade off)
    capture: str = "clock"
    speed: float = 0.0
    metres: float = float("nan")
    floor_frames: int = 0  # of the frames, those the floor took (the blade may be on, little travel)
    code: str = "current"
    path: str = "shipped"  # the decision path (PATHS)
    blade_on: float = float("nan")  # shares of the window the blade was on, and judged by the ground rule
    by_ground: float = float("nan")
    poses: int = 0  # received on localisation/pose in the window
    priority: str = "default"
    cpu_s: dict[str, float] = field(default_factory=dict)
    rss_mib: dict[str, float] = field(default_factory=dict)
    frames: int = 0  # published by the camera in the window
    embedded: int = 0  # embedded by the embedder in the window
    latency_ms: list[float] = field(default_factory=list)

    def ms_per_frame(self, service: str | None = None) -> float:
        cpu = sum(self.cpu_s.values()) if service is None else self.cpu_s[service]
        return 1e3 * cpu / self.frames if self.frames else float("nan")

    def s_per_metre(self) -> float:
        return sum(self.cpu_s.values()) / self.metres if self.metres > 0 else float("nan")

    def core_pct(self, service: str | None = None) -> float:
        cpu = sum(self.cpu_s.values()) if service is None else self.cpu_s[service]
        return 100 * cpu / self.window_s

    def p(self, q: float) -> float:
        return float(np.percentile(self.latency_ms, q)) if self.latency_ms else float("nan")


@contextlib.contextmanager
def busy_loops(n: int) -> Iterator[None]:
    """``n`` processes spinning on a core each, killed on the way out whatever happens."""
    procs: list[subprocess.Popen] = []
    try:
        for _ in range(n):
            procs.append(subprocess.Popen(BUSY_LOOP))
        yield
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()


def service_args(name: str, work: Path, args: argparse.Namespace, weights: Path | None, tree: Path = ROOT,
                 drive: tuple[str, float] | None = None, path: str = "shipped") -> list[str]:
    """The shipped settings file of ``name`` (in ``tree``'s configs/) plus the bench's few overrides and the path's."""
    if name == "router":
        return []
    argv = ["--config", str(tree / "configs" / f"{name}.toml")]
    if name == "actuator" and drive is not None and drive[1] > fitted_max(tree) and path != "frame":  # configured for its speed
        argv += ["--set", f"spots.planner.speed_max_mps={drive[1] * 4 / 3:g}"]
    if name == "density":
        argv += ["--set", f'state_dir="{work / "state"}"', "--set", f"patrol.switch_after_n={args.patrol}"]
    elif name == "recorder":
        argv += ["--set", f'directory="{work / "recordings"}"']
    elif name == "camera":
        argv += ["--set", f"fps={args.fps}"]
        if drive is not None and drive[1] > fitted_max(tree) and old_odometry_limit(tree):
            argv += ["--set", f"visual.odometry.max_speed_mps={drive[1] * 4 / 3:g}"]  # a tree whose odometry stopped at 0.6 m/s
        if drive is not None and (tree / "shared" / "capture.py").exists():  # a tree from before issue 22 has neither
            capture, speed = drive
            argv += ["--set", f"capture={capture}"]
            argv += ["--set", f"source.speed_mps={speed}"] if speed > 0 else ["--set", "source.drive=standing"]
        if args.frame is not None:
            argv += ["--set", f"source.width={args.frame[0]}", "--set", f"source.height={args.frame[1]}"]
    elif name == "embedder" and weights is not None:
        argv += ["--set", "backbone.type=plantnet-resnet50", "--set", f'backbone.weights="{weights}"']
    argv += [arg for pair in PATHS[path].get(name, []) for arg in ("--set", pair)]  # last: the path's word wins
    return argv


def log_tails(group: ProcessGroup, logs: Path, lines: int = 15) -> str:
    """The last lines of the logs of the services that ended (all of them when none did): the logs go with the temp dir."""
    names = list(group.exited()) or list(group.procs)
    tails = []
    for name in names:
        with contextlib.suppress(OSError):
            tails.append(f"--- {name}.log\n" + "\n".join((logs / f"{name}.log").read_text().splitlines()[-lines:]))
    return "\n".join(tails)


def wait_for(what: str, done, group: ProcessGroup, logs: Path, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        if group.exited():
            raise BenchError(f"a service died while waiting for {what}: {group.exited()}\n{log_tails(group, logs)}")
        if time.monotonic() > deadline:
            raise BenchError(f"no {what} after {timeout_s:.0f} s\n{log_tails(group, logs)}")
        time.sleep(0.1)


def travel(session) -> tuple[float, int]:
    """The camera's ``travelled_m`` and ``frames_by_floor`` (camera/stats); NaN, 0 where it does not say."""
    replies = [r for r in session.get(KEYS.stats("camera"), timeout=5.0) if r.ok is not None]
    detail = decode(replies[0].ok.payload.to_bytes(), Stats).detail if replies else None
    return getattr(detail, "travelled_m", float("nan")), getattr(detail, "frames_by_floor", 0)


def run_once(label: str, args: argparse.Namespace, work: Path, weights: Path | None, competitors: int,
             camera: bool = True, variant: Variant | None = None, drive: tuple[str, float] | None = None,
             path: str = "shipped") -> Result:
    """Start the process set, wait for the mow stage (standing: the first frame; without camera, a quiet bus), measure one window."""
    variant = variant or Variant("current", ROOT)
    work.mkdir(parents=True)
    logs = work / "logs"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    names = [s for s in SERVICES if camera or s != "camera"]
    kind = "idle" if not camera else "standing" if drive is not None and drive[1] == 0 else "driving"
    result = Result(label, "plantnet-resnet50" if weights else "efficientnet-lite0", competitors, args.window, kind, code=variant.code,
                    path=path, priority=variant.priority, capture=drive[0] if drive else "clock", speed=drive[1] if drive else 0.0)
    with TreeGroup(endpoint, logs, variant.tree, variant.nice) as group:
        group.start("router")
        session = open_session(BusSettings(connect=[endpoint], open_timeout_s=30))
        try:
            watch = Watch(session)
            upstream = [s for s in names if s not in {"router", "camera"}]
            for name in upstream:
                group.start(name, *service_args(name, work, args, weights, variant.tree, drive, path))
            wait_for("liveliness of every service", lambda: set(upstream) <= watch.alive, group, logs, 120)
            if camera:
                group.start("camera", *service_args("camera", work, args, weights, variant.tree, drive, path))
                if kind == "standing":  # one view, then nothing while the blade is off
                    wait_for("the first frame", lambda: watch.counter("camera", "processed") >= 1, group, logs, 120)
                else:
                    wait_for("mow-stage decision", watch.mowing.is_set, group, logs, 120 + 10 * args.patrol / args.fps)
            time.sleep(args.settle)  # the start-up and the patrol→mow switch (τ, index build) pass
            group.check_niceness()
            with busy_loops(competitors):
                time.sleep(1.0 if competitors else 0.0)
                cpu0 = {name: tree_cpu_s(group.procs[name].pid) for name in names}
                frames0, embedded0 = watch.counter("camera", "processed"), watch.counter("embedder", "processed")
                seq0 = watch.newest_seq()
                m0, floor0 = travel(session) if camera else (float("nan"), 0)
                t0 = time.monotonic()
                time.sleep(args.window)
                cpu1 = {name: tree_cpu_s(group.procs[name].pid) for name in names}
                result.window_s = (t1 := time.monotonic()) - t0
                result.blade_on, result.by_ground, result.poses = *watch.blade_shares(t0, t1), watch.poses_between(t0, t1)
                result.metres, result.floor_frames = (a - b for a, b in zip(travel(session) if camera else (m0, 0), (m0, floor0)))
                result.frames = watch.counter("camera", "processed") - frames0
                result.embedded = watch.counter("embedder", "processed") - embedded0
                result.latency_ms = watch.latencies_after(seq0)
                result.rss_mib = {name: tree_rss_mib(group.procs[name].pid) for name in names}
            if group.exited():
                raise BenchError(f"a service died during the window: {group.exited()}\n{log_tails(group, logs)}")
            result.cpu_s = {name: cpu1[name] - cpu0[name] for name in names}
        finally:
            session.close()
    return result


def variants(args: argparse.Namespace) -> list[Variant]:
    """Every (code, priority) a row runs in, baseline first."""
    trees = ([("baseline", args.baseline)] if args.baseline else []) + [("current", ROOT)]
    nice = {"default": [{}], "deploy": [deploy_niceness()], "both": [{}, deploy_niceness()]}[args.priority]
    return [Variant(code, tree, n) for code, tree in trees for n in nice]


def main(args: argparse.Namespace) -> int:
    notes = [f"`python bench/pipeline.py {' '.join(sys.argv[1:])}`".replace("  ", " "),
             f"Shipped configs/ settings, synthetic camera at {args.fps:g} fps, patrol.switch_after_n = {args.patrol}, "
             f"each run a fresh process set, {args.settle:g} s after the first mow decision before the window. "
             "CPU: utime + stime of each process tree (/proc), per frame the camera published in the window. "
             "Latency: the actuator's camera→blade figure on every blade/state it sent in the window."]
    if args.baseline:
        notes.append(f"code: baseline = the services, shared/ and configs/ of {args.baseline}; current = this tree; "
                     "each row runs both back to back.")
    if args.path != "shipped":
        notes.append("path: shipped = configs/ as they are; " + "; ".join(
            f"{name} = shipped with --set {' '.join(f'{svc}:{pair}' for svc, pairs in sets.items() for pair in pairs)}"
            for name, sets in PATHS.items() if sets and name in args.path.split(",")) + ". Blade on / by ground: shares of "
            "the window by the actuator's blade/state (each held until the next). A drive faster than the shipped planner's "
            f"speed_max_mps ({fitted_max(ROOT):g}) sets it to 4/3 of its speed (the margins of a robot configured for it).")
    if args.priority != "default":
        notes.append("priority: deploy = each service at the Nice= of its systemd unit "
                     f"({', '.join(f'{k} {v}' for k, v in deploy_niceness().items())}), busy loops at 0; default = all at 0.")
    competitors = [int(c) for c in args.competitors.split(",")]
    results: list[Result] = []
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-") as tmp:
        tmp_path = Path(tmp)
        weights = None
        backbones = [] if args.idle_only else args.backbone.split(",")
        if "plantnet-resnet50" in backbones:
            from shared.backbones import save_plantnet_checkpoint
            from shared.backbones.resnet50 import ResNet50, randomize_

            weights = tmp_path / "resnet50_weights_best_acc.tar"
            save_plantnet_checkpoint(randomize_(ResNet50(), seed=0).state_dict(), weights)
            notes.append("plantnet-resnet50: the ResNet50 structure with random weights (timing only), "
                         "written as a Pl@ntNet-300K checkpoint to a temporary file.")
        drives = [(c, float(v)) for v in filter(None, args.speed.split(",")) for c in args.capture.split(",")]
        paths = args.path.split(",")
        runs = [(b, c, v, p, d) for b in backbones for c in competitors for v in variants(args) for d in drives for p in paths]
        standing = [] if args.no_standing or args.idle_only else [(v, p) for v in variants(args) if not v.nice for p in paths]
        idle_runs = [] if args.no_idle else [v for v in variants(args) if not v.nice]
        total = len(runs) + len(standing) + len(idle_runs)
        for i, (backbone, n, variant, path, drive) in enumerate(runs):
            label = f"{backbone}-{n}-{variant.code}-{variant.priority}-{path}-{drive[0]}-{drive[1]:g}"
            print(f"[{i + 1}/{total}] {backbone}, {n} busy loop(s), {variant.code} code, {variant.priority} priority, "
                  f"{path} path, capture {drive[0]} at {drive[1]:g} m/s ...", flush=True)
            r = run_once(label, args, tmp_path / label, weights if backbone == "plantnet-resnet50" else None, n,
                         variant=variant, drive=drive, path=path)
            print(f"    {r.frames} frames ({r.floor_frames} by floor) over {r.metres:.2f} m, total {r.ms_per_frame():.1f} ms/frame, "
                  f"{r.s_per_metre():.3f} s/m, {r.core_pct():.1f} % of a core, blade on {100 * r.blade_on:.0f} % (by ground "
                  f"{100 * r.by_ground:.0f} %), p50 {r.p(50):.1f} ms, p99 {r.p(99):.1f} ms", flush=True)
            results.append(r)
        for j, (variant, path) in enumerate(standing):
            print(f"[{len(runs) + j + 1}/{total}] standing, blade off, {variant.code} code, {path} path ...", flush=True)
            r = run_once(f"standing-{variant.code}-{path}", args, tmp_path / f"standing-{variant.code}-{path}", None, 0,
                         variant=variant, drive=("travel", 0.0), path=path)
            print(f"    {r.frames} frames, " + ", ".join(f"{s} {r.core_pct(s):.2f} %" for s in r.cpu_s), flush=True)
            results.append(r)
        for j, variant in enumerate(idle_runs):
            print(f"[{len(runs) + len(standing) + j + 1}/{total}] idle, no camera, {variant.code} code ...", flush=True)
            r = run_once(f"idle-{variant.code}", args, tmp_path / f"idle-{variant.code}", None, 0, camera=False,
                         variant=variant)
            print("    " + ", ".join(f"{s} {r.core_pct(s):.2f} %" for s in r.cpu_s), flush=True)
            results.append(r)
    table = markdown(results, args, notes)
    print("\n" + table)
    if args.out:
        args.out.write_text(table)
        print(f"wrote {args.out}")
    return 0


def _frame_size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 1920x1080, got {text!r}") from None
    return width, height


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fps", type=float, default=10.0, help="camera rate; with capture travel its ceiling (default 10)")
    parser.add_argument("--capture", default="travel,clock", help="camera capture(s), comma-separated: travel, clock (default both)")
    parser.add_argument("--speed", default="0.3,0.6", help="synthetic robot speeds, m/s, comma-separated (default 0.3,0.6)")
    parser.add_argument("--no-standing", action="store_true", help="skip the standing run (robot parked, blade off)")
    parser.add_argument("--window", type=float, default=20.0, help="measurement window per run, s (default 20)")
    parser.add_argument("--settle", type=float, default=3.0, help="s after the first mow decision before measuring (default 3)")
    parser.add_argument("--patrol", type=int, default=50, help="patrol embeddings before mowing (default 50)")
    parser.add_argument("--competitors", default="0,1,2", help="busy-loop counts, comma-separated (default 0,1,2)")
    parser.add_argument("--backbone", default="efficientnet-lite0",
                        help="efficientnet-lite0, plantnet-resnet50 (random weights), or both comma-separated")
    parser.add_argument("--frame", type=_frame_size, help="synthetic camera frame size, e.g. 1920x1080 (default: configs/camera.toml's)")
    parser.add_argument("--baseline", type=Path, metavar="DIR",
                        help="also run every row with the code and configs/ of this checkout (the old revision), side by side")
    parser.add_argument("--priority", choices=("default", "deploy", "both"), default="default",
                        help="niceness of the services: all 0 (default), the systemd units' Nice= (deploy), or each row both ways")
    parser.add_argument("--path", default="shipped", help="decision paths, comma-separated: shipped (configs/ as they are), "
                        "ground (with the actuator's ground rule, shipped since 2026-12-24: for an older --baseline), noground (without "
                        "it), frame (per-frame decisions, no pose), 5hz (the camera and its visual pose at 5 Hz, the planner's "
                        "step 8 cm) (default shipped)")
    parser.add_argument("--no-idle", action="store_true", help="skip the idle run")
    parser.add_argument("--idle-only", action="store_true", help="only the idle run(s)")
    parser.add_argument("--out", type=Path, help="write the Markdown table here")
    args = parser.parse_args(argv)
    if not set(args.capture.split(",")) <= {"travel", "clock"}:
        parser.error(f"--capture: give travel and/or clock, comma-separated, got {args.capture!r}")
    for b in args.backbone.split(","):
        if b not in {"efficientnet-lite0", "plantnet-resnet50"}:
            parser.error(f"--backbone: unknown {b!r}; give efficientnet-lite0 and/or plantnet-resnet50")
    if args.baseline is not None and not (args.baseline / "services" / "__init__.py").exists():
        parser.error(f"--baseline: {args.baseline} is not a biomow checkout (no services/__init__.py); "
                     "make one with `git worktree add DIR REV`")
    if not set(args.path.split(",")) <= set(PATHS):
        parser.error(f"--path: give {', '.join(PATHS)}, comma-separated, got {args.path!r}")
    if args.idle_only and args.no_idle:
        parser.error("--idle-only and --no-idle exclude each other")
    return args


def _interrupt(*_: object) -> None:
    raise KeyboardInterrupt


if __name__ == "__main__":
    # Ctrl-C and SIGTERM unwind the same way, through every ProcessGroup and busy loop's cleanup
    # (SIGINT is ignored in a process started in the background by a script, so set it here too).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        sys.exit(main(parse_args()))
    except BenchError as exc:
        print(f"bench/pipeline.py: {exc}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("bench/pipeline.py: interrupted; every process it started was stopped", file=sys.stderr)
        sys.exit(130)
