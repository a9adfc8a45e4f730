"""The monitor's web page and its data, served by aiohttp from this package alone (no CDN, no outside request).

    GET /                  the page (static/index.html), which charts with the vendored uPlot
    GET /static/...        its JavaScript and CSS
    GET /api/state         everything the monitor knows (JSON): the run, the processes, the latest round's graph,
                           the curves, the fault log, the monitor's own rejections
    GET /api/rows/{name}   the last rows of one process (env_server, agent_<i>) as its CSV has them
    GET /events            server-sent events: one ``state`` event with everything, then an ``update`` event with
                           what is new whenever something changed (checked every ``poll_s``)
"""
from __future__ import annotations

import asyncio
import json
import re
from pathlib import Path

from aiohttp import web

from monitor.state import MonitorState

STATIC = Path(__file__).resolve().parent / "static"
HEARTBEAT_S = 10.0
_NAME = re.compile(r"env_server|topology|agent_(0|[1-9][0-9]{0,8})")


def _json(obj) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


def make_app(state: MonitorState, *, poll_s: float = 0.25) -> web.Application:
    app = web.Application()
    app["closing"] = asyncio.Event()

    async def index(_request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    async def api_state(_request: web.Request) -> web.Response:
        return web.Response(text=_json(state.snapshot()), content_type="application/json")

    async def api_rows(request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if not _NAME.fullmatch(name):
            raise web.HTTPNotFound(text=f"no process {name[:40]!r}")
        return web.Response(text=_json(state.rows_of(name)), content_type="application/json")

    async def events(request: web.Request) -> web.StreamResponse:
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache",
                                           "X-Accel-Buffering": "no"})
        await resp.prepare(request)
        cursor, seen, kind = None, -1, "state"
        quiet = 0.0
        closing = request.app["closing"]
        try:
            while not closing.is_set():
                if state.version != seen:
                    view, cursor = state.updates(cursor)
                    seen = view["version"]
                    await resp.write(f"event: {kind}\ndata: {_json(view)}\n\n".encode())
                    kind, quiet = "update", 0.0
                elif quiet >= HEARTBEAT_S:
                    await resp.write(b": alive\n\n")
                    quiet = 0.0
                try:
                    await asyncio.wait_for(closing.wait(), poll_s)
                except asyncio.TimeoutError:
                    quiet += poll_s
        except (ConnectionResetError, asyncio.CancelledError):
            pass
        return resp

    app.router.add_get("/", index)
    app.router.add_get("/api/state", api_state)
    app.router.add_get("/api/rows/{name}", api_rows)
    app.router.add_get("/events", events)
    app.router.add_static("/static/", STATIC)
    return app
