"""The operator station's web application (Starlette): the page, its JSON API and server-sent
events, over a :class:`~harness.web.runner.LotRunner`.

Safety (docs/operator-station.md):

- Bound to loopback by default. On any other address a station token is required on every
  request: the operator opens ``/?token=…`` once, and the page then carries it in an
  HttpOnly, SameSite=Strict cookie (or a client sends ``X-Station-Token``). A request without
  it is 401.
- A POST is refused (403) unless its body is JSON (``Content-Type: application/json``, which a
  cross-site form cannot send without a CORS preflight this server never grants) and its
  ``Origin`` (and ``Sec-Fetch-Site``, when the browser sends them) say it comes from this
  station's own page.
- One lot at a time (the runner, and the station lock under ``harness accept``); the state
  every browser sees is the runner's, so two browsers show the same.
"""

from __future__ import annotations

import asyncio
import hmac
import json
from collections.abc import AsyncIterator, Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import Any

from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.base import BaseHTTPMiddleware
from starlette.requests import Request
from starlette.responses import (
    FileResponse,
    JSONResponse,
    RedirectResponse,
    Response,
    StreamingResponse,
)
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from harness.core.errors import HarnessError
from harness.station.attempts import parse_file_name
from harness.station.config import NAME_PATTERN
from harness.web.runner import Busy, LotRunner

TOKEN_COOKIE = "harness_station_token"
TOKEN_HEADER = "x-station-token"
#: How often an event stream looks for a change (s), and sends a keep-alive comment (s).
POLL_S = 0.1
KEEPALIVE_S = 15.0


def static_dir() -> Path:
    return Path(str(resources.files("harness.web") / "static"))


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


class _Guard(BaseHTTPMiddleware):
    """The token (when one is set) on every request, and the CSRF rules on every POST."""

    def __init__(self, app: Any, token: str | None) -> None:
        super().__init__(app)
        self.token = token

    def _has_token(self, request: Request) -> bool:
        assert self.token is not None
        given = request.headers.get(TOKEN_HEADER) or request.cookies.get(TOKEN_COOKIE) or ""
        return hmac.compare_digest(given.encode(), self.token.encode())

    async def dispatch(self, request: Request,
                       call_next: Callable[[Request], Awaitable[Response]]) -> Response:
        if self.token is not None and not self._has_token(request):
            offered = request.query_params.get("token")
            if request.method == "GET" and request.url.path == "/" and offered is not None \
                    and hmac.compare_digest(offered.encode(), self.token.encode()):
                response = RedirectResponse("/", status_code=303)
                response.set_cookie(TOKEN_COOKIE, self.token, httponly=True, samesite="strict")
                return response
            return _error(401, "station token required: open the page as /?token=… "
                               "(harness serve printed it)")
        if request.method not in ("GET", "HEAD"):
            why = _cross_site(request)
            if why is not None:
                return _error(403, why)
        return await call_next(request)


def _cross_site(request: Request) -> str | None:
    """Why a state-changing request is refused, or None when it comes from the page."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != "application/json":
        return "refused: a station request is JSON from the station's own page"
    site = request.headers.get("sec-fetch-site")
    if site is not None and site not in ("same-origin", "none"):
        return f"refused: a cross-site request ({site})"
    origin = request.headers.get("origin")
    if origin is not None:
        host = request.headers.get("host", "")
        if origin not in (f"http://{host}", f"https://{host}"):
            return f"refused: a request from another site ({origin})"
    return None


async def _body(request: Request) -> dict[str, Any]:
    try:
        doc = json.loads(await request.body())
    except ValueError:
        raise HarnessError("request body: expected a JSON object") from None
    if not isinstance(doc, dict):
        raise HarnessError("request body: expected a JSON object")
    return doc


def create_app(runner: LotRunner, *, token: str | None = None) -> Starlette:
    """The application over ``runner``; ``token`` (None on loopback) guards every request."""

    def state_json() -> dict[str, Any]:
        with runner.lock:
            return runner.view.to_dict()

    async def index(request: Request) -> Response:
        return FileResponse(static_dir() / "index.html", headers={"Cache-Control": "no-store"})

    async def state(request: Request) -> Response:
        return JSONResponse(state_json(), headers={"Cache-Control": "no-store"})

    async def unit_live(request: Request) -> Response:
        serial = request.path_params["serial"]
        with runner.lock:
            live = runner.view.unit_live(serial)
        if live is None:
            return _error(404, f"unit {serial!r}: not in the current lot")
        return JSONResponse(live)

    async def events(request: Request) -> Response:
        async def stream() -> AsyncIterator[str]:
            last = -1
            idle = 0.0
            while not await request.is_disconnected():
                with runner.lock:
                    version = runner.view.version
                if version != last:
                    last = version
                    idle = 0.0
                    yield f"event: state\ndata: {json.dumps(state_json())}\n\n"
                elif idle >= KEEPALIVE_S:
                    idle = 0.0
                    yield ": keep-alive\n\n"
                await asyncio.sleep(POLL_S)
                idle += POLL_S

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store",
                                          "X-Accel-Buffering": "no"})

    def action(fn: Callable[[dict[str, Any]], Any], status: int = 200
               ) -> Callable[[Request], Awaitable[Response]]:
        async def endpoint(request: Request) -> Response:
            try:
                body = await _body(request)
                # the runner's work is short, but may touch the disk: off the event loop
                await asyncio.to_thread(fn, body)
            except Busy as exc:
                return _error(409, str(exc))
            except HarnessError as exc:
                return _error(400, str(exc))
            return JSONResponse(state_json(), status_code=status)
        return endpoint

    def _text(body: dict[str, Any], key: str) -> str:
        value = body.get(key)
        if not isinstance(value, str):
            raise HarnessError(f"{key}: expected a string")
        return value

    def _serials(body: dict[str, Any]) -> list[str]:
        value = body.get("serials")
        if not isinstance(value, list) or not all(isinstance(s, str) for s in value):
            raise HarnessError("serials: expected a list of strings, one per slot")
        return value

    def _n(body: dict[str, Any]) -> int:
        n = body.get("n")
        if not isinstance(n, int) or isinstance(n, bool):
            raise HarnessError("n: expected the prompt's number")
        return n

    reports = runner.setup.reports_dir

    async def report_file(request: Request) -> Response:
        """A lot's pages and passports, nothing else of the reports root (its keys stay)."""
        lot, name = request.path_params["lot"], request.path_params["name"]
        kind = parse_file_name(name)
        if not NAME_PATTERN.fullmatch(lot) or (name != "index.html" and (
                kind is None or kind.kind == "journal")):
            return _error(404, f"{lot}/{name}: not a page or passport of a lot")
        path = reports / lot / name
        if not path.is_file():
            return _error(404, f"{lot}/{name}: no such file")
        return FileResponse(path, headers={"Cache-Control": "no-store"})

    routes = [
        Route("/", index),
        Route("/api/state", state),
        Route("/api/events", events),
        Route("/api/unit/{serial}/live", unit_live),
        Route("/api/sign-in", action(lambda b: runner.sign_in(_text(b, "operator"))),
              methods=["POST"]),
        Route("/api/sign-out", action(lambda b: runner.sign_out()), methods=["POST"]),
        Route("/api/start", action(lambda b: runner.start(_serials(b)), 202), methods=["POST"]),
        Route("/api/answer", action(lambda b: runner.answer(_n(b), _text(b, "answer"))),
              methods=["POST"]),
        Route("/api/abort", action(lambda b: runner.abort(), 202), methods=["POST"]),
        Route("/api/resume", action(lambda b: runner.resume(_text(b, "lot")), 202),
              methods=["POST"]),
        Mount("/static", app=StaticFiles(directory=static_dir()), name="static"),
        Route("/reports/{lot}/{name}", report_file),
    ]
    return Starlette(routes=routes, middleware=[Middleware(_Guard, token=token)])
