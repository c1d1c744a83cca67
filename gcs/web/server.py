"""The web view's HTTP and WebSocket server (aiohttp), run in the caller's asyncio loop.

Routes:

* ``GET /`` and ``GET /static/...``: the page and its assets, shipped in the package
  (no CDN, nothing from the internet);
* ``GET /ws``: a WebSocket that sends the ``hello`` message (the mission's layout and
  the history so far), then every published frame;
* ``GET /api/status``: the last frame as JSON (read-only);
* ``POST /api/command``: ``{"command": "hold" | "land"}`` with the flight's token in
  the ``X-GCS-Token`` header (or the body's ``token``). A request without the token,
  or with a wrong one, is refused with HTTP 403 and reported through ``on_refused``.

Viewing needs no token; commanding does. The token is compared with
:func:`hmac.compare_digest`. The server binds to loopback unless told otherwise.

Why the status may be read without the token: it is what the page shows (positions,
modes, the events), it carries no token and changes nothing, and by default only this
machine can reach it. A token on viewing would only keep out the operator's own second
tab; the token guards what matters, the commands.

What guards the view from other web sites in the operator's browser (every request,
the page, the status and the WebSocket included):

* the ``Host`` header (DNS rebinding: a site whose name its DNS re-points to 127.0.0.1
  would otherwise read the status and the WebSocket as same-origin): it must name
  the bound address, ``localhost`` or a name given in ``allowed_hosts``; a loopback
  server also takes the other loopback literals (127.0.0.1, ::1), a server bound to
  every interface (0.0.0.0, ::) any IP literal (no DNS name is involved then) and this
  machine's host name;
  anything else, or no ``Host`` at all, is refused with HTTP 403;
* the ``Origin`` header where a browser sends one (the WebSocket, which the browser's
  same-origin rule does not cover, and the commands): its host must pass the same
  check. Programs that send no ``Origin`` (curl, scripts) are not refused for it.

Publishing never waits for a browser: :meth:`WebServer.publish` serializes a frame
once and puts it in every client's bounded queue, dropping that client's oldest
frame when the queue is full; a task per client does the (awaited) sends.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import logging
import socket
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from ..errors import GcsError

log = logging.getLogger("gcs.web")

STATIC = Path(__file__).resolve().parent / "static"
"""The page's assets (package data)."""

CLIENT_QUEUE = 4
"""Frames queued per browser before its oldest is dropped."""

MAX_CLIENTS = 32
"""WebSocket clients served at once (more get HTTP 503)."""

COMMANDS = ("hold", "land")
"""What ``POST /api/command`` accepts."""


@dataclass(eq=False)
class _Client:
    ws: web.WebSocketResponse
    queue: asyncio.Queue = field(default_factory=lambda: asyncio.Queue(CLIENT_QUEUE))
    dropped: int = 0
    sent: int = 0


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` -> (host, port); defaults 127.0.0.1 and 0
    (a free port). Raises ValueError with the allowed forms."""
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = text, ""
    host = host.strip("[]") or "127.0.0.1"
    if port_s == "":
        return host, 0
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"--web {text!r}: the port must be a number 0..65535 (HOST:PORT, HOST or :PORT)") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"--web {text!r}: port {port} is outside 0..65535 (0: a free port)")
    return host, port


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and localhost."""
    return host in ("localhost", "::1") or host.startswith("127.")


def _ip(host: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        return None


def hostname_of(authority: str) -> str:
    """The host of a ``Host`` header or an ``Origin``'s authority (``HOST[:PORT]``,
    ``[V6]:PORT``; an Origin's ``scheme://`` is dropped); "" if there is none."""
    text = authority.strip()
    if "://" in text:
        text = text.split("://", 1)[1].split("/", 1)[0]
    text = text.rsplit("@", 1)[-1]
    if text.startswith("["):
        end = text.find("]")
        return text[1:end] if end > 0 else ""
    host, sep, port = text.partition(":")
    if sep and (not port.isdigit() or ":" in port):
        return ""  # a bare IPv6 or garbage: no browser sends that
    return host


def host_allowed(host: str, bound: str, extra: Iterable[str] = ()) -> bool:
    """Whether a request's ``Host`` hostname ``host`` (no port) may reach a server bound
    to ``bound``: the bound address, ``localhost``, a name in ``extra``; the loopback
    literals for a loopback server; any IP literal for a server on every interface
    (module docstring). Names compare case-insensitively, without a trailing dot."""
    name = host.strip("[]").rstrip(".").lower()
    if not name:
        return False
    if name == "localhost" or name == bound.strip("[]").lower() or name in {e.rstrip(".").lower() for e in extra}:
        return True
    ip, bound_ip = _ip(name), _ip(bound)
    if ip is None:
        return False
    if bound_ip is None:  # bound by name (localhost): its loopback literals
        return is_loopback(bound) and ip.is_loopback
    if bound_ip.is_unspecified:
        return True
    return ip == bound_ip or (bound_ip.is_loopback and ip.is_loopback)


class WebServer:
    """Serves the page and pushes frames to every connected browser.

    ``hello()`` gives the message a new WebSocket client gets first; ``on_command(cmd,
    who)`` carries out an accepted command and returns what was done (text);
    ``on_refused(text)`` reports a refused request. ``token`` None: no commands.
    ``allowed_hosts``: further names a browser may use for this server (e.g. the
    machine's name when it serves a network; see the module docstring).
    """

    def __init__(
        self,
        host: str,
        port: int,
        hello: Callable[[], dict[str, Any]],
        *,
        token: str | None = None,
        on_command: Callable[[str, str], str] | None = None,
        on_refused: Callable[[str], None] | None = None,
        allowed_hosts: Iterable[str] = (),
    ) -> None:
        self.host, self.port = host, port
        extra = tuple(allowed_hosts)
        bound = _ip(host)
        if bound is not None and bound.is_unspecified:  # serving the network: this machine's name too
            extra += (socket.gethostname(),)
        self.allowed_hosts = extra
        """Names besides the bound address and localhost that ``Host`` may give (a server
        on every interface adds this machine's host name)."""
        self._hello = hello
        self._token = token
        self._on_command = on_command
        self._on_refused = on_refused
        self._clients: set[_Client] = set()
        self._tasks: set[asyncio.Task] = set()
        self._runner: web.AppRunner | None = None
        self.last_frame: str = "{}"
        """The last frame published, serialized."""
        self.published = 0
        """Frames published."""
        self.dropped = 0
        """Frames dropped for slow clients (all clients)."""
        self.refused = 0
        """Command requests refused (no or wrong token)."""
        self.refused_hosts = 0
        """Requests refused for their ``Host`` or ``Origin`` (another site's name)."""

    # -- life cycle -------------------------------------------------------------------
    async def start(self) -> str:
        """Bind and serve; return the base URL (``http://HOST:PORT/``). Raises
        :class:`GcsError` when the address cannot be bound (in use, not this host's)."""
        app = web.Application(middlewares=[self._guard])
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/status", self._status)
        app.router.add_post("/api/command", self._command)
        app.router.add_static("/static", STATIC, show_index=False)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port, reuse_address=True)
        try:
            await site.start()
        except OSError as err:
            await self._runner.cleanup()
            self._runner = None
            raise GcsError(f"--web {self.host}:{self.port}: cannot listen there: {err.strerror or err}") from None
        server = site._server
        assert isinstance(server, asyncio.Server)  # what a started TCPSite serves with
        sock = server.sockets[0]  # the bound port (0 asks for a free one)
        self.port = int(sock.getsockname()[1])
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    async def stop(self) -> None:
        """Close every client and the listening socket."""
        for c in list(self._clients):
            try:
                await asyncio.wait_for(c.ws.close(), 1.0)
            except (TimeoutError, ConnectionError, RuntimeError):
                pass
        for t in list(self._tasks):
            t.cancel()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    # -- publishing -----------------------------------------------------------------------
    def publish(self, frame: dict[str, Any]) -> None:
        """Queue ``frame`` for every client; never blocks (a full queue drops its oldest)."""
        text = json.dumps(frame, separators=(",", ":"), allow_nan=False)
        self.last_frame = text
        self.published += 1
        for c in self._clients:
            self._offer(c, text)

    def _offer(self, c: _Client, text: str) -> None:
        if c.queue.full():
            try:
                c.queue.get_nowait()
            except asyncio.QueueEmpty:
                pass
            c.dropped += 1
            self.dropped += 1
        c.queue.put_nowait(text)

    def broadcast(self, message: dict[str, Any]) -> None:
        """Queue a non-frame message (e.g. the end of the flight) for every client."""
        text = json.dumps(message, separators=(",", ":"), allow_nan=False)
        for c in self._clients:
            self._offer(c, text)

    @property
    def clients(self) -> int:
        """Browsers connected now."""
        return len(self._clients)

    # -- handlers ----------------------------------------------------------------------------
    def _foreign(self, request: web.Request) -> str | None:
        """Why ``request`` comes from another site's name (None: it does not)."""
        host = request.headers.get("Host")
        if not host:
            return "no Host header"
        if not host_allowed(hostname_of(host), self.host, self.allowed_hosts):
            return f"Host {host!r} is not this server's"
        origin = request.headers.get("Origin")
        if origin is not None and (request.path == "/ws" or request.method != "GET"):
            if not host_allowed(hostname_of(origin), self.host, self.allowed_hosts):
                return f"Origin {origin!r} is another site"
        return None

    @web.middleware
    async def _guard(
        self, request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        why = self._foreign(request)
        if why is None:
            return await handler(request)
        self.refused_hosts += 1
        self._report(f"{request.method} {request.path} from {request.remote or '?'} refused: {why}")
        return web.Response(status=403, text=f"refused: {why}\n")

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def _status(self, request: web.Request) -> web.Response:
        return web.Response(
            text=self.last_frame, content_type="application/json", headers={"Cache-Control": "no-store"}
        )

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if len(self._clients) >= MAX_CLIENTS:
            return web.Response(status=503, text=f"at most {MAX_CLIENTS} viewers")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=64 * 1024)
        await ws.prepare(request)
        c = _Client(ws)
        await ws.send_str(json.dumps(self._hello(), separators=(",", ":"), allow_nan=False))
        self._clients.add(c)
        sender = asyncio.ensure_future(self._send_loop(c))
        self._tasks.add(sender)
        try:
            async for msg in ws:  # the page sends nothing we act on; read to see it close
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            self._clients.discard(c)
            sender.cancel()
            self._tasks.discard(sender)
        return ws

    async def _send_loop(self, c: _Client) -> None:
        try:
            while not c.ws.closed:
                text = await c.queue.get()
                await c.ws.send_str(text)
                c.sent += 1
        except (ConnectionError, RuntimeError):  # the browser went away
            pass

    async def _command(self, request: web.Request) -> web.Response:
        peer = request.remote or "?"
        try:
            body = await request.json()
            if not isinstance(body, dict):
                raise ValueError("not an object")
        except (ValueError, json.JSONDecodeError):
            body = {}
        command = str(body.get("command", ""))
        given = request.headers.get("X-GCS-Token") or str(body.get("token") or "")
        if self._token is None or self._on_command is None:
            return self._refuse(peer, command, "this view takes no commands", 403)
        if not given:
            return self._refuse(peer, command, "no token", 403)
        if not hmac.compare_digest(given.encode(), self._token.encode()):
            return self._refuse(peer, command, "wrong token", 403)
        if command not in COMMANDS:
            return web.json_response(
                {"ok": False, "error": f"command must be one of {', '.join(COMMANDS)}"}, status=400
            )
        detail = self._on_command(command, f"web view ({peer})")
        return web.json_response({"ok": True, "command": command, "detail": detail})

    def _refuse(self, peer: str, command: str, why: str, status: int) -> web.Response:
        self.refused += 1
        self._report(f"{command or 'a'} command from {peer} refused: {why}")
        return web.json_response({"ok": False, "error": why}, status=status)

    def _report(self, text: str) -> None:
        log.info(text)
        if self._on_refused is not None:
            try:
                self._on_refused(text)
            except Exception:  # reporting must not break the server
                log.exception("on_refused failed")
