"""``biomow demo``: start a router and the camera on its synthetic lawn, and watch what arrives.

Everything runs as separate processes on a private loopback port, so the demo never clashes
with a router already running on the machine. Logs of each process go to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from services.launcher import ProcessGroup
from services.tap.__main__ import describe
from shared.bus import BusError, BusSettings, free_tcp_port, open_session
from shared.codec import DecodeError, decode
from shared.entrypoint import exit_now, install_stop_signals
from shared.keys import Keys
from shared.logs import setup_logging
from shared.messages import Frame


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="biomow demo",
        description="Run the pipeline that exists so far (router + synthetic-lawn camera) as separate "
        "processes and print what arrives on the bus, like `biomow tap` would.",
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to watch (default 5)")
    parser.add_argument("--fps", type=float, default=10.0, help="camera rate (default 10)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="folder for process logs (default out/demo)")
    parser.add_argument("--show", type=int, default=5, help="print this many messages in full (default 5)")
    return parser.parse_args(argv)


def cli(argv=None) -> int:
    args = parse_args(argv)
    setup_logging("ERROR")
    stop = threading.Event()
    install_stop_signals(stop)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = Keys()
    received: list[tuple[float, bytes]] = []
    lock = threading.Lock()
    with ProcessGroup(endpoint, log_dir=args.out) as group:
        group.start("router")
        group.start("camera", "--set", f"fps={args.fps}")
        try:
            session = open_session(BusSettings(connect=[endpoint], open_timeout_s=30), stop)
        except BusError as exc:
            print(f"biomow demo: {exc} (see {args.out}/router.log)", file=sys.stderr)
            return 1

        def on_frame(sample) -> None:
            with lock:
                received.append((time.monotonic(), sample.payload.to_bytes()))

        sub = session.declare_subscriber(keys.frame, on_frame)
        print(f"biomow demo: router on {endpoint}, camera on a synthetic lawn at {args.fps:g} fps; watching {keys.frame}")
        t0 = time.monotonic()
        shown = 0
        while not stop.is_set() and time.monotonic() - t0 < args.seconds:
            if group.exited():
                print(f"biomow demo: a process ended early: {group.exited()} (logs in {args.out})", file=sys.stderr)
                break
            with lock:
                pending = received[shown : args.show]
            for _, payload in pending:
                print("  " + describe(keys.frame, payload)[:160])
                shown += 1
            stop.wait(0.1)
        sub.undeclare()
        session.close()
    return _summary(received, args)


def _summary(received: list[tuple[float, bytes]], args: argparse.Namespace) -> int:
    frames: list[Frame] = []
    bad = 0
    for _, payload in received:
        try:
            frames.append(decode(payload, Frame))
        except DecodeError:
            bad += 1
    if not frames:
        print(f"biomow demo: no frames arrived (logs in {args.out})", file=sys.stderr)
        return 1
    span = received[-1][0] - received[0][0]
    rate = (len(frames) - 1) / span if span > 0 else 0.0
    seqs = [f.seq for f in frames]
    in_order = seqs == sorted(seqs)
    mean_kb = sum(len(f.data) for f in frames) / len(frames) / 1024
    print(
        f"biomow demo: {len(frames)} frames ({frames[0].width}×{frames[0].height} JPEG, {mean_kb:.1f} KiB avg) "
        f"at {rate:.1f} Hz, seq {'in order' if in_order else 'OUT OF ORDER'}, {bad} undecodable; logs in {args.out}"
    )
    return 0 if in_order and not bad else 1


if __name__ == "__main__":
    exit_now(cli())
