"""The pipeline bench's Markdown tables (bench/pipeline.py): one row per run, the idle and standing runs apart."""

from __future__ import annotations

import argparse
import os

from shared.launcher import START_ORDER

SERVICES = START_ORDER  # router, actuator, density, embedder, camera, recorder


def _f(x: float, digits: int = 1) -> str:
    return "n/a" if x != x else f"{x:.{digits}f}"


def markdown(results: list, args: argparse.Namespace, notes: list[str]) -> str:
    """The tables of bench/pipeline.py's ``Result`` rows: per frame and per metre, RSS, idle and standing."""
    loaded = [r for r in results if r.kind != "idle"]
    idle = [r for r in results if r.kind in ("idle", "standing")]
    frame = f"{args.frame[0]}x{args.frame[1]}" if args.frame else "455x256"
    lines = [f"# Pipeline at {args.fps:g} fps, {frame} frames: CPU per frame, RSS, camera→blade latency "
             f"({args.window:g} s windows, {os.cpu_count()} cores)", ""]
    if loaded:
        head = " | ".join(f"{s} ms/frame" for s in SERVICES)
        lines += [f"| code | path | priority | backbone | busy loops | capture | m/s | frames (by floor) | metres | frames/m | embedded | "
                  f"poses/s | {head} | **total ms/frame** | **CPU s/m** | total % of a core (CPU per s) | blade on % | by ground % | "
                  "RSS total (MiB) | camera→blade p50 (ms) | p99 (ms) |",
                  "|" + "---|" * (len(SERVICES) + 21)]
        for r in loaded:
            per = " | ".join(_f(r.ms_per_frame(s), 2) for s in SERVICES)
            per_m = r.frames / r.metres if r.metres > 0 else float("nan")
            lines.append(f"| {r.code} | {r.path} | {r.priority} | {r.backbone} | {r.competitors} | {r.capture} | {r.speed:g} | "
                         f"{r.frames} ({r.floor_frames}) | {_f(r.metres, 2)} | {_f(per_m)} | {r.embedded} | {_f(r.poses / r.window_s)} | "
                         f"{per} | **{_f(r.ms_per_frame(), 1)}** | **{_f(r.s_per_metre(), 3)}** | {_f(r.core_pct())} | "
                         f"{_f(100 * r.blade_on)} | {_f(100 * r.by_ground)} | {_f(sum(r.rss_mib.values()), 0)} | {_f(r.p(50))} | {_f(r.p(99))} |")
        lines += ["", "CPU per metre per process (s/m) and RSS at the end of each window (MiB, process tree summed):", "",
                  "| code | path | busy loops | m/s | " + " | ".join(f"{s} s/m" for s in SERVICES) + " | "
                  + " | ".join(f"{s} MiB" for s in SERVICES) + " |",
                  "|" + "---|" * (2 * len(SERVICES) + 4)]
        for r in loaded:
            lines.append(f"| {r.code} | {r.path} | {r.competitors} | {r.speed:g} | "
                         + " | ".join(_f(r.cpu_s[s] / r.metres if r.metres > 0 else float("nan"), 3) for s in SERVICES) + " | "
                         + " | ".join(_f(r.rss_mib[s], 0) for s in SERVICES) + " |")
    if idle:
        names = [s for s in SERVICES if s in idle[0].cpu_s]
        lines += ["", f"Idle (camera not started) and standing (robot parked, density in patrol: blade off), "
                  f"{idle[0].window_s:.0f} s windows: % of a core per process (RSS MiB in brackets)", "",
                  "| run | code | path | " + " | ".join(SERVICES) + " | total |", "|" + "---|" * (len(SERVICES) + 4)]
        for r in idle:
            lines.append(f"| {r.kind} | {r.code} | {r.path} | " + " | ".join(
                f"{r.core_pct(s):.2f} % ({r.rss_mib[s]:.0f})" if s in r.cpu_s else "—" for s in names) + f" | {r.core_pct():.2f} % |")
    lines += ["", *notes] if notes else []
    return "\n".join(lines) + "\n"
