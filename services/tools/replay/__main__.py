"""``biomow replay FILE... [--speed X] [--keys PATTERN]``: republish recordings on the bus."""

from __future__ import annotations

import argparse
import sys
import threading

from pydantic import ValidationError

from services.tools.replay.player import ReplayRefused, ReplayResult, ReplaySettings, plan, replay
from shared.bus import DEFAULT_ROUTER, BusError, BusSettings
from shared.config import ConfigError, format_validation_error
from shared.entrypoint import run_cli, run_tool
from shared.recording import RecordingError, RecordingInfo


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="biomow replay",
        description="Republish recordings made by `biomow recorder`: the same payloads in the same order, with the "
        "recorded timing (scaled by --speed). E.g. replace the camera with a recorded drive: "
        "`biomow replay drive.mcap --keys camera/frame --restamp`.",
    )
    parser.add_argument("files", nargs="+", metavar="FILE", help="recordings (.mcap), replayed one after the other")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="1 = original timing (default), 2 = twice as fast, 0 = no pacing")
    pace.add_argument("--as-fast-as-possible", action="store_true", help="no pacing (same as --speed 0)")
    parser.add_argument("--keys", default="**", metavar="PATTERN", help="what to replay, e.g. camera/frame or 'density/**' (relative keys match any robot; default all)")
    parser.add_argument("--robot-id", default=None, help="publish under biomow/ROBOT_ID/ instead of the recorded robot id")
    parser.add_argument("--restamp", action="store_true", help="give Frames the current capture time (and --robot-id) so a live pipeline does not refuse them as stale")
    parser.add_argument("--max-gap", type=float, default=None, metavar="S", help="shorten pauses longer than S seconds")
    parser.add_argument("--wait-subscribers", type=float, default=2.0, metavar="S", help="wait up to S s for subscribers before starting (default 2)")
    parser.add_argument("--allow-live-actuator", action="store_true", help="replay density/decision even onto a robot whose actuator is alive (blades may move!)")
    parser.add_argument("--connect", default=DEFAULT_ROUTER, help=f"router endpoint (default {DEFAULT_ROUTER})")
    parser.add_argument("--wait-router", type=float, default=10.0, metavar="S", help="give up if no router within S seconds (default 10)")
    return parser.parse_args(argv)


def settings_from(args: argparse.Namespace) -> ReplaySettings:
    """Validated settings; a bad value is a :class:`ConfigError` naming the field (exit code 2)."""
    try:
        return ReplaySettings(
            files=args.files,
            speed=0.0 if args.as_fast_as_possible else args.speed,
            keys=args.keys,
            robot_id=args.robot_id,
            restamp=args.restamp,
            max_gap_s=args.max_gap,
            wait_subscribers_s=args.wait_subscribers,
            allow_live_actuator=args.allow_live_actuator,
            bus=BusSettings(connect=[args.connect], open_timeout_s=args.wait_router),
        )
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source="command line")) from None


def planned(argv=None) -> tuple[ReplaySettings, list[RecordingInfo]]:
    """The settings and every file's summary: a bad file fails before anything is published."""
    settings = settings_from(parse_args(argv))
    return settings, plan(settings)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def cli(argv=None, out=None) -> int:
    out = out or sys.stdout

    def run(checked: tuple[ReplaySettings, list[RecordingInfo]], stop: threading.Event) -> None:
        settings, infos = checked
        report(settings, replay(settings, stop, infos), stop.is_set(), out)

    return run_tool("replay", lambda: planned(argv), run, refused=(ConfigError,), failed=(RecordingError, ReplayRefused, BusError))


def report(settings: ReplaySettings, result: ReplayResult, stopped: bool, out) -> None:
    """What went out: messages per key, frames restamped, and whether a signal cut it short."""
    pace = "no pacing" if settings.speed == 0 else f"speed {settings.speed:g}×"
    print(
        f"replayed {_count(result.published, 'message')} on {_count(len(result.per_key), 'key')} "
        f"from {_count(len(settings.files), 'file')} in {result.seconds:.2f} s ({pace})",
        file=out,
    )
    for key, count in sorted(result.per_key.items()):
        print(f"  {key}  {count}", file=out)
    if result.restamped:
        print(f"  {result.restamped} frames restamped", file=out)
    if stopped:
        print("stopped early by a signal", file=out)


if __name__ == "__main__":
    run_cli(cli)
