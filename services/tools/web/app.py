"""The Starlette app: the page, ``GET /api/state``, the latest frame, server-sent events, controls.

Routes:
    ``/``                     the page (static/index.html, no build step, nothing from a CDN)
    ``GET /api/state``        the snapshot as JSON (:meth:`BusState.snapshot`)
    ``GET /api/frame``        the latest JPEG exactly as the camera sent it; ``X-Frame-Seq`` names it
    ``GET /api/events``       server-sent events: the snapshot at ``update_hz``, latest only; the
                              place map only in the first event and when it changed
    ``POST /api/control/mow``        end the patrol
    ``POST /api/control/reset``      start a new patrol; needs ``{"confirm": "reset"}``
    ``POST /api/control/tau-share``  spare about this share of the lawn: ``{"share": 0.15}``

Controls are POSTs with a JSON body, so another site's form cannot send one (a browser sends
cross-origin JSON only after a CORS preflight this app never grants). With ``login`` set every
route needs HTTP basic authentication (Starlette's AuthenticationMiddleware).
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import json
import secrets
from pathlib import Path

from starlette.applications import Starlette
from starlette.authentication import AuthCredentials, AuthenticationBackend, AuthenticationError, SimpleUser
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.middleware.authentication import AuthenticationMiddleware
from starlette.requests import HTTPConnection, Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Route

from services.tools.web.state import PAGE_OPS, BusState, share_error

STATIC = Path(__file__).resolve().parent / "static"


class BasicAuth(AuthenticationBackend):
    """HTTP basic authentication against one user name and password (compared in constant time)."""

    def __init__(self, user: str, password: str) -> None:
        if not password:
            raise ValueError("the login password is empty")
        self._user, self._password = user.encode(), password.encode()

    async def authenticate(self, conn: HTTPConnection):
        scheme, _, token = conn.headers.get("authorization", "").partition(" ")
        if scheme.lower() != "basic":
            raise AuthenticationError("login required")
        try:
            user, _, password = base64.b64decode(token, validate=True).partition(b":")
        except (binascii.Error, ValueError):
            raise AuthenticationError("malformed credentials") from None
        # both compared, always: the time taken says nothing about which one was wrong.
        good = secrets.compare_digest(user, self._user) & secrets.compare_digest(password, self._password)
        if not good:
            raise AuthenticationError("wrong user name or password")
        return AuthCredentials(["authenticated"]), SimpleUser(user.decode(errors="replace"))


def _unauthorized(_conn: HTTPConnection, exc: Exception) -> Response:
    return JSONResponse({"ok": False, "message": str(exc)}, status_code=401, headers={"WWW-Authenticate": 'Basic realm="biomow"'})


def create_app(state: BusState, update_hz: float = 5.0, login: tuple[str, str] | None = None) -> Starlette:
    """The web app over ``state``.

    Args:
        update_hz: the rate of server-sent snapshots, and so the most frames a page loads per second.
        login: (user, password) for HTTP basic authentication; None on loopback.
    """
    if not 0 < update_hz <= 30:
        raise ValueError(f"update_hz must be in (0, 30], got {update_hz}")
    period = 1.0 / update_hz

    async def page(_request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def api_state(_request: Request) -> Response:
        return JSONResponse(state.snapshot(), headers={"Cache-Control": "no-store"})

    async def api_frame(_request: Request) -> Response:
        latest = state.frame()
        if latest is None:
            return JSONResponse({"ok": False, "message": "no frame yet"}, status_code=404, headers={"Cache-Control": "no-store"})
        seq, data = latest
        return Response(data, media_type="image/jpeg", headers={"X-Frame-Seq": str(seq), "Cache-Control": "no-store"})

    async def api_events(request: Request) -> Response:
        async def stream():
            yield f"retry: 1000\nevent: config\ndata: {json.dumps({'update_hz': update_hz})}\n\n"
            sent = None  # the place map can hold thousands of places: sent again only when it changed
            while not await request.is_disconnected():
                version = state.places_version
                yield f"data: {json.dumps(state.snapshot(places=version != sent))}\n\n"
                sent = version
                await asyncio.sleep(period)

        return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    async def api_control(request: Request) -> Response:
        op = request.path_params["op"]
        if op not in PAGE_OPS:
            return JSONResponse({"ok": False, "message": f"unknown control {op!r}; there are {', '.join(PAGE_OPS)}"}, status_code=404)
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return JSONResponse({"ok": False, "message": "controls take a JSON body (Content-Type: application/json)"}, status_code=415)
        try:
            body = json.loads(await request.body() or b"{}")
        except ValueError:
            return JSONResponse({"ok": False, "message": "the body is not JSON"}, status_code=400)
        if op == "reset" and (not isinstance(body, dict) or body.get("confirm") != "reset"):
            return JSONResponse(
                {"ok": False, "message": 'reset throws the lawn\'s memory bank away: confirm with {"confirm": "reset"}'}, status_code=400
            )
        share = None
        if op == "tau-share":
            share = body.get("share") if isinstance(body, dict) else None
            if (why := share_error(share)) is not None:
                return JSONResponse({"ok": False, "message": why}, status_code=400)
        result = await run_in_threadpool(state.control, op, share)
        return JSONResponse({"ok": result.ok, "message": result.message, "detail": result.detail}, status_code=result.status)

    routes = [
        Route("/", page),
        Route("/api/state", api_state),
        Route("/api/frame", api_frame),
        Route("/api/events", api_events),
        Route("/api/control/{op}", api_control, methods=["POST"]),
    ]
    middleware = []
    if login is not None:
        middleware.append(Middleware(AuthenticationMiddleware, backend=BasicAuth(*login), on_error=_unauthorized))
    return Starlette(routes=routes, middleware=middleware)
