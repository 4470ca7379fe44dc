"""``biomow demo --out DIR``: the paper's mock-up lawn experiment, end to end through real services.

Starts router, actuator, density, embedder, recorder and the camera on a simulated 6 × 4 m lawn
(``sim`` source) as separate processes on a private loopback port. The robot patrols (blades
off) while the density service learns the lawn, then mows: each frame ahead of the blades is
embedded, judged common (mow) or rare (spare), and the blades follow. Writes map.png,
places.png (the density's place map), metrics.json, the MCAP recording and the process logs
into DIR, and prints a summary, and a warning where the numbers need one (τ never set, a spared
share far from the rule's aim).

The parts: :mod:`.options` (command line), :mod:`.plan` (what each service is told),
:mod:`.run` and :mod:`.watch` (the processes and what the bus shows of them), :mod:`.report`
(metrics.json and the summary).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from shared.entrypoint import UsageError, exit_now, install_stop_signals


def cli(argv: list[str] | None = None) -> int:
    from services.tools.demo.options import parse_options

    try:
        options = parse_options(argv)  # every option checked before a process starts
    except UsageError as exc:
        print(f"biomow demo: {exc}", file=sys.stderr)
        return 2
    from services.tools.demo.plan import service_overrides, sim_source
    from services.tools.demo.report import DemoMetrics, LawnReport, banner, summary, warnings
    from services.tools.demo.run import DemoError, prepare_out, run
    from shared.bus import free_tcp_port
    from shared.logs import setup_logging

    setup_logging("ERROR")
    prepare_out(options)
    stop = threading.Event()
    install_stop_signals(stop)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    overrides = service_overrides(options)
    started = time.monotonic()
    print(banner(options, endpoint))
    try:
        seen = run(options, endpoint, overrides, stop)
    except DemoError as exc:
        print(f"biomow demo: {exc}", file=sys.stderr)
        return 1
    lawn = LawnReport.read(options.out / "lawn.json")
    metrics = DemoMetrics.of(lawn, seen, wall_time_s=round(time.monotonic() - started, 1))
    metrics.write(options.out / "metrics.json")
    print(summary(metrics, options.out))
    sim = sim_source(options).sim.lawn
    print(place_map(options.out, (sim.width_m, sim.height_m)))
    said = warnings(metrics, options)
    for line in said:
        print(f"biomow demo: warning: {line}", file=sys.stderr)
    return 1 if metrics.tau is None else 0


def place_map(out: Path, lawn_m: tuple[float, float]) -> str:
    """places.png, the biodiversity map of the session; the line saying so and what it counts.

    Drawn from the run's recording, so its mow and spare are the published decisions the summary
    counts (and ``biomow map`` on the recording draws the same); without a recording, from the
    density's state, whose place table keeps the frame decisions — the caption says which.
    """
    from services.tools.map.plot import save_place_map
    from services.tools.map.sources import MapSourceError, from_recording, from_state_dir
    from shared.recording import RecordingError

    try:
        recordings = sorted(out.glob("biomow_mower_*.mcap"))
        pm = from_recording(recordings[-1]) if recordings else from_state_dir(out / "state")
        pm.lawn_m = lawn_m
        save_place_map(pm, out / "places.png", title="biomow demo: the place map of the session")
    except (MapSourceError, RecordingError, OSError) as exc:
        return f"  no place map: {exc}"
    return f"  wrote {out / 'places.png'}: {pm.caption()}"


if __name__ == "__main__":
    exit_now(cli())
