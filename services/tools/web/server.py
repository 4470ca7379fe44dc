"""The page's server: the bus state and uvicorn running together, as one context manager."""

from __future__ import annotations

import logging
import threading
import time

import uvicorn

from services.tools.observer import serve_url
from services.tools.web.app import create_app
from services.tools.web.options import WebOptions
from services.tools.web.state import BusState
from shared.lifecycle import Lifecycle

log = logging.getLogger("biomow.web")


class WebServer(Lifecycle):
    """``with WebServer(options) as web:`` serves ``web.url`` until the block ends.

    The bus is joined in the background, so the page is up (showing "offline") while the
    router is not; uvicorn runs in its own thread and is told to exit on close.
    """

    what = "the web server"

    def __init__(self, options: WebOptions) -> None:
        self.options = options
        self.state = BusState(
            options.bus, options.robot_id, options.role, options.identity, stale_s=options.stale_s, patrol_n=options.patrol_n
        )
        app = create_app(self.state, options.update_hz, options.login)
        config = uvicorn.Config(
            app, host=options.host, port=options.port, log_level="warning", access_log=False, lifespan="off",
            timeout_graceful_shutdown=1, ssl_certfile=options.certfile, ssl_keyfile=options.keyfile,
        )
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="web-http", daemon=True)

    @property
    def port(self) -> int:
        return self._server.servers[0].sockets[0].getsockname()[1]

    @property
    def url(self) -> str:
        return serve_url("https" if self.options.certfile else "http", self.options.host, self.port) + "/"

    def _open(self) -> None:
        self.state.start()
        self._thread.start()
        deadline = time.monotonic() + 10
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.state.close()
                raise OSError(f"could not serve on {self.options.host}:{self.options.port} (taken, or not an address of this machine?)")
            time.sleep(0.02)

    def _close(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=5)
        self.state.close()
