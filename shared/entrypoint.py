"""Command-line entry shared by every service: ``--config``, ``--set``, signals → stop event.

A service package exposes ``main(settings, stop)`` and a settings model; this module parses
arguments, validates settings before anything opens (exit code 2 with the field name on a bad
value), and turns SIGTERM/SIGINT into the stop event so the service shuts down cleanly.
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel

from shared.bus import BusError
from shared.config import ConfigError, deep_merge, load_settings, set_overrides
from shared.logs import setup_logging

S = TypeVar("S", bound=BaseModel)
T = TypeVar("T")


class ExitCode(int):
    """A service ``main``'s chosen process exit code (plain results, e.g. a frame count, are not)."""


def exit_now(code: int) -> None:
    """Flush output and leave without interpreter finalisation.

    zenoh's background threads may still deliver a callback while CPython finalises; the thread
    then cannot take the GIL, is unwound through Rust frames, and the process aborts ("FATAL:
    exception not rethrown") instead of exiting with ``code``. Every biomow process has closed
    its sessions and files by the time it gets here, so skipping finalisation loses nothing.
    """
    logging.shutdown()
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        _drop_stdout()
    sys.stderr.flush()
    os._exit(code)


def run_cli(cli: Callable[[], int]) -> None:
    """Run a command's ``cli`` and exit with its code; a closed stdout ends it quietly.

    ``biomow record info ... | head`` closes the pipe early; the next write raises
    BrokenPipeError. The reader has what it wanted, so that is a normal end (exit 0), not a
    traceback. A broken pipe that is not stdout's (a socket, a child) is still an error.
    """
    try:
        code = cli()
        sys.stdout.flush()
    except BrokenPipeError:
        if not _stdout_closed():
            raise
        _drop_stdout()
        code = 0
    exit_now(code)


def _stdout_closed() -> bool:
    """Whether nobody reads stdout any more (the read end of its pipe is closed)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (OSError, ValueError):
        return True


def _drop_stdout() -> None:
    """Point stdout at /dev/null, as the Python docs advise on SIGPIPE, so no later flush fails."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def install_stop_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop`` (main thread only)."""

    def handler(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def tool_parser(name: str, description: str, raw: bool = False) -> argparse.ArgumentParser:
    """The parser of ``biomow NAME``: its name in usage lines and errors; ``raw`` keeps the description's line breaks."""
    formatter = argparse.RawDescriptionHelpFormatter if raw else argparse.HelpFormatter
    return argparse.ArgumentParser(prog=f"biomow {name}", description=description, formatter_class=formatter)


class UsageError(ValueError):
    """A command line that cannot work (exit code 2): the message says what to give instead."""


#: Exit code of a tool stopped with Ctrl-C (128 + SIGINT, what a shell reports for it).
INTERRUPTED = 130


def output_file(path: Path, suffixes: Sequence[str], flag: str = "--out") -> Path:
    """The file a tool's ``--out`` names: its suffix added when it has none, its folder created.

    Checked before any work, so a run never ends in a traceback after minutes of embedding.

    Raises:
        UsageError: ``path`` is a folder, or has a suffix other than ``suffixes``.
    """
    if path.is_dir():
        raise UsageError(f"{flag} {path} is a folder; give a file name, e.g. {flag} {path / ('name' + suffixes[0])}")
    if not path.suffix:
        path = path.with_name(path.name + suffixes[0])
    elif path.suffix.lower() not in suffixes:
        raise UsageError(f"{flag} {path}: this writes {' or '.join(suffixes)}; name it {path.with_suffix(suffixes[0])}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot create its folder {path.parent}: {exc.strerror or exc}") from None
    return path


def progress_bar(total: int | None, desc: str, unit: str, *, off: bool = False, **kwargs):
    """A tqdm bar on stderr; none with ``off`` (``--no-progress``) or when stderr is not a terminal.

    A bar redraws itself with carriage returns: in a log file or a CI job's output each redraw
    is a line of its own, so there it is replaced by one line saying what started.
    """
    from tqdm import tqdm

    terminal = sys.stderr.isatty()
    if not off and not terminal:
        print(f"{desc}: {total if total is not None else '?'} {unit}{'' if total == 1 else 's'} ...", file=sys.stderr, flush=True)
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=off or not terminal, **kwargs)


#: the ``--set`` example of a service that names none of its own: a key every service has.
GENERIC_EXAMPLE = ("log_level=DEBUG",)


def service_parser(name: str, description: str, example: Sequence[str] = GENERIC_EXAMPLE) -> argparse.ArgumentParser:
    """The parser of ``biomow NAME`` for a service; ``example``: ``KEY=VALUE`` pairs of its own settings for ``--set``'s help."""
    parser = tool_parser(name, description)
    parser.add_argument("--config", type=Path, help="settings file (.toml or .json); built-in defaults without it")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override one setting, e.g. {' '.join('--set ' + pair for pair in example)} (repeatable)",
    )
    parser.add_argument("--print-config", action="store_true", help="print the resolved settings as JSON and exit")
    return parser


def run_service(
    name: str,
    description: str,
    settings_model: type[S],
    main: Callable[[S, threading.Event], object],
    argv: Sequence[str] | None = None,
    options: Callable[[argparse.ArgumentParser], None] | None = None,
    option_overrides: Callable[[argparse.Namespace], dict] | None = None,
    example: Sequence[str] = GENERIC_EXAMPLE,
) -> int:
    """Parse, validate, check what the settings name (:func:`preflight`), run ``main`` until a signal; returns the exit code.

    Args:
        options: adds service-specific flags to the parser.
        option_overrides: turns those flags into settings overrides (applied before ``--set``).
        example: ``KEY=VALUE`` pairs of this service's settings that ``--help`` shows for ``--set``.
    """
    parser = service_parser(name, description, example)
    if options is not None:
        options(parser)
    args = parser.parse_args(argv)
    try:
        overrides = deep_merge(option_overrides(args) if option_overrides else {}, set_overrides(args.set))
        settings = load_settings(settings_model, args.config, env_prefix=f"BIOMOW_{name.upper()}", overrides=overrides)
    except ConfigError as exc:
        print(f"biomow {name}: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        print(settings.model_dump_json(indent=2))
        return 0
    try:
        preflight(settings)
    except ConfigError as exc:
        print(f"biomow {name}: {exc}", file=sys.stderr)
        return 2
    return run_main(name, settings, main)


def preflight(settings: BaseModel, prefix: str = "") -> None:
    """Check what the settings name outside the process (folders, files, devices) before anything opens.

    Every model in the settings tree may define ``preflight()``, raising ValueError with a
    message that starts with its field name (``path: ...``); this walks the tree, depth first,
    so a service refuses a missing camera folder or weights file at once (exit code 2) instead
    of after waiting for the router or loading a network.

    Raises:
        ConfigError: one line, the field's dotted name first (``source.path: ...``).
    """
    for field in type(settings).model_fields:
        value = getattr(settings, field)
        if isinstance(value, BaseModel):
            preflight(value, f"{prefix}{field}.")
    check = getattr(settings, "preflight", None)
    if callable(check):
        try:
            check()
        except ValueError as exc:
            raise ConfigError(f"{prefix}{exc}") from None


def run_main(name: str, settings: S, main: Callable[[S, threading.Event], object]) -> int:
    """Run a validated service ``main`` until a signal; returns the process exit code.

    ``main`` may return an :class:`ExitCode` to choose the exit code (a watchdog parent
    passing on its child's); any other result means 0.
    """
    setup_logging(getattr(settings, "log_level", "INFO"))
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        code = main(settings, stop)
    except BusError as exc:
        if stop.is_set():
            return 0
        print(f"biomow {name}: {exc}", file=sys.stderr)
        return 1
    except (ValueError, OSError, RuntimeError) as exc:
        # Start-up problems (weights, devices, files) are the user's to fix: say what, not a traceback.
        logging.getLogger(f"biomow.{name}").debug("start-up failed", exc_info=True)
        print(f"biomow {name}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return int(code) if isinstance(code, ExitCode) else 0


def run_tool(
    name: str,
    check: Callable[[], T],
    main: Callable[[T, threading.Event], object],
    *,
    refused: tuple[type[Exception], ...] = (),
    failed: tuple[type[Exception], ...] = (),
    log_level: str | None = "INFO",
    stop_signals: bool = True,
) -> int:
    """Run a flag-driven tool (web, foxglove, tap, replay, calibrate): check its command line, then ``main`` until a signal.

    ``check()`` parses and validates before anything opens; logging and the stop signals are set
    up only after it. A ``refused`` error (a value that cannot work) ends it with exit code 2, a
    ``failed`` one (a port taken, an unreadable file) with 1, either as ``biomow NAME: message``
    on stderr, wherever it was raised. ``main`` may return an :class:`ExitCode`; else 0.

    Args:
        log_level: for :func:`setup_logging`; None leaves logging as Python starts it.
        stop_signals: SIGTERM and SIGINT set ``main``'s stop event; False for a tool that runs to its
            end at once (calibrate), which Ctrl-C interrupts as Python does.
    """
    try:
        checked = check()
        if log_level is not None:
            setup_logging(log_level)
        stop = threading.Event()
        if stop_signals:
            install_stop_signals(stop)
        code = main(checked, stop)
    except refused as exc:
        print(f"biomow {name}: {exc}", file=sys.stderr)
        return 2
    except failed as exc:
        print(f"biomow {name}: {exc}", file=sys.stderr)
        return 1
    return int(code) if isinstance(code, ExitCode) else 0
