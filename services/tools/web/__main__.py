"""``biomow web``: serve the live page until SIGINT/SIGTERM."""

from __future__ import annotations

import sys
import threading

from services.tools.observer import ObserverArgumentError
from services.tools.web.options import WebOptions, options_of, parse_args
from services.tools.web.server import WebServer
from shared.entrypoint import run_cli, run_tool


def main(options: WebOptions, stop: threading.Event) -> int:
    with WebServer(options) as web:
        who = f"as {options.identity} ({options.role})" if options.identity else "on the plain loopback bus"
        login = f", login {options.login[0]}" if options.login else ""
        print(f"biomow web: {web.url} — watching {options.bus.connect[0]} {who}{login}", file=sys.stderr, flush=True)
        if options.login and not options.certfile:
            print("biomow web: WARNING the login and the page cross the network unencrypted; give --certfile/--keyfile", file=sys.stderr)
        stop.wait()
    return 0


def cli(argv=None) -> int:
    return run_tool("web", lambda: options_of(parse_args(argv)), main, refused=(ObserverArgumentError,), failed=(OSError,))


if __name__ == "__main__":
    run_cli(cli)
