"""The web view's server (gcs.web.server) over real sockets on 127.0.0.1: the page and
its assets, the token on commands, the WebSocket's hello and frames, and a browser
that reads nothing never blocking the publisher."""

from __future__ import annotations

import asyncio
import time

import aiohttp
import pytest

from gcs.web.server import CLIENT_QUEUE, WebServer

TOKEN = "s3cret-token_abc"


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 30))


async def _server(**kw) -> tuple[WebServer, str, list, list]:
    commands: list = []
    refused: list = []

    def on_command(cmd: str, who: str) -> str:
        commands.append((cmd, who))
        return f"did {cmd}"

    srv = WebServer(
        "127.0.0.1",
        0,
        lambda: {"type": "hello", "n": 2},
        token=TOKEN,
        on_command=on_command,
        on_refused=refused.append,
        **kw,
    )
    url = await srv.start()
    return srv, url, commands, refused


def test_page_assets_and_status():
    async def main():
        srv, url, _, _ = await _server()
        try:
            async with aiohttp.ClientSession() as s:
                pages = (("", "text/html"), ("static/app.js", "javascript"), ("static/style.css", "text/css"))
                for path, kind in pages:
                    async with s.get(url + path) as r:
                        assert r.status == 200 and kind in r.headers["Content-Type"]
                        body = await r.text()
                        assert "http://" not in body.replace("http://www.w3.org/2000/svg", "")  # nothing remote
                srv.publish({"type": "frame", "phase": "mission"})
                async with s.get(url + "api/status") as r:
                    assert (await r.json())["phase"] == "mission"
        finally:
            await srv.stop()

    run(main())


def test_commands_need_the_token():
    async def main():
        srv, url, commands, refused = await _server()
        try:
            async with aiohttp.ClientSession() as s:

                async def post(body, headers=None):
                    async with s.post(url + "api/command", json=body, headers=headers or {}) as r:
                        return r.status, await r.json()

                assert (await post({"command": "land"}))[0] == 403
                assert (await post({"command": "land"}, {"X-GCS-Token": TOKEN[:-1] + "x"}))[0] == 403
                assert (await post({"command": "land", "token": "nope"}))[0] == 403
                assert commands == [] and len(refused) == 3
                assert "no token" in refused[0] and "wrong token" in refused[1]
                st, body = await post({"command": "reboot"}, {"X-GCS-Token": TOKEN})
                assert st == 400 and commands == []
                st, body = await post({"command": "land"}, {"X-GCS-Token": TOKEN})
                assert st == 200 and body["detail"] == "did land"
                st, body = await post({"command": "hold", "token": TOKEN})
                assert st == 200 and [c for c, _ in commands] == ["land", "hold"]
                assert "127.0.0.1" in commands[0][1]
        finally:
            await srv.stop()

    run(main())


def test_view_without_token_takes_no_commands():
    async def main():
        srv = WebServer("127.0.0.1", 0, lambda: {"type": "hello"})
        url = await srv.start()
        try:
            async with aiohttp.ClientSession() as s:
                async with s.post(url + "api/command", json={"command": "land", "token": "x"}) as r:
                    assert r.status == 403
        finally:
            await srv.stop()

    run(main())


def test_websocket_hello_then_frames():
    async def main():
        srv, url, _, _ = await _server()
        try:
            async with aiohttp.ClientSession() as s:
                async with s.ws_connect(url + "ws") as ws:
                    assert (await ws.receive_json(timeout=5))["type"] == "hello"
                    while srv.clients == 0:
                        await asyncio.sleep(0.01)
                    for k in range(3):
                        srv.publish({"type": "frame", "k": k})
                    got = [(await ws.receive_json(timeout=5))["k"] for _ in range(3)]
                    assert got == [0, 1, 2]
        finally:
            await srv.stop()

    run(main())


def test_a_browser_that_reads_nothing_never_blocks_the_publisher():
    """A client that stops reading: its queue stays at CLIENT_QUEUE frames, older ones
    are dropped, publish() returns at once, and a second client still gets every frame."""

    async def main():
        srv, url, _, _ = await _server()
        big = "x" * 200_000  # fills the socket buffers within a few frames
        try:
            async with aiohttp.ClientSession() as s:
                stalled = await s.ws_connect(url + "ws", max_msg_size=0)
                await stalled.receive_json(timeout=5)
                async with s.ws_connect(url + "ws", max_msg_size=0) as good:
                    await good.receive_json(timeout=5)
                    while srv.clients < 2:
                        await asyncio.sleep(0.01)
                    worst = 0.0
                    for k in range(200):
                        t = time.perf_counter()
                        srv.publish({"type": "frame", "k": k, "pad": big})
                        worst = max(worst, time.perf_counter() - t)
                        await asyncio.sleep(0.001)
                        assert (await good.receive_json(timeout=5))["k"] == k
                    assert worst < 0.05, f"publish took {worst * 1e3:.1f} ms"
                    assert srv.dropped > 100
                    assert all(c.queue.qsize() <= CLIENT_QUEUE for c in srv._clients)
                await stalled.close()
        finally:
            await srv.stop()

    run(main())


@pytest.mark.parametrize("bad", ["127.0.0.1:99999", "127.0.0.1:x"])
def test_fly_refuses_a_bad_web_address(bad, tmp_path):
    import subprocess

    from flights import WAYPOINTS, gcs_cmd

    p = subprocess.run(
        gcs_cmd("fly", str(WAYPOINTS), "--dry-run", "--web", bad),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, p.stdout + p.stderr
    assert "--web" in p.stderr and "Traceback" not in p.stderr


def test_an_address_in_use_is_a_clear_error():
    import socket

    from gcs.errors import GcsError

    async def main():
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            s.listen()
            port = s.getsockname()[1]
            srv = WebServer("127.0.0.1", port, dict)
            with pytest.raises(GcsError, match=f"--web 127.0.0.1:{port}: cannot listen there"):
                await srv.start()

    run(main())


def _raw_get(url: str, head: str, version: str = "1.1") -> int:
    """Status of ``GET /api/status`` sent over a plain socket with the header lines ``head``."""
    import socket
    from urllib.parse import urlsplit

    u = urlsplit(url)
    with socket.create_connection((u.hostname, u.port), timeout=5) as s:
        s.sendall(f"GET /api/status HTTP/{version}\r\n{head}Connection: close\r\n\r\n".encode())
        data = b""
        while chunk := s.recv(4096):
            data += chunk
    return int(data.split(b" ", 2)[1])


def test_status_needs_no_token_but_other_sites_names_are_refused():
    """DNS rebinding: a request naming another host (a site whose DNS now points at
    127.0.0.1) is refused on every route, the WebSocket and the commands included,
    even with the right token; this server's own names are served. A WebSocket or a
    command from a page of another origin is refused too."""

    async def main():
        srv, url, commands, refused = await _server()
        port = srv.port
        try:
            srv.publish({"type": "frame", "phase": "mission"})
            async with aiohttp.ClientSession() as s:
                for host in (
                    f"127.0.0.1:{port}",
                    f"localhost:{port}",
                    "localhost",
                    f"127.0.0.2:{port}",
                    f"[::1]:{port}",
                    f"LOCALHOST.:{port}",
                ):
                    async with s.get(url + "api/status", headers={"Host": host}) as r:
                        assert r.status == 200, host
                        assert (await r.json())["phase"] == "mission"
                for host in (f"evil.example:{port}", "attacker.test", f"192.168.1.7:{port}", f"localhost.evil:{port}"):
                    for path in ("", "api/status", "static/app.js"):
                        async with s.get(url + path, headers={"Host": host}) as r:
                            assert r.status == 403, (host, path)
                    async with s.post(
                        url + "api/command", json={"command": "land"}, headers={"Host": host, "X-GCS-Token": TOKEN}
                    ) as r:
                        assert r.status == 403
                with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                    await s.ws_connect(url + "ws", headers={"Host": f"evil.example:{port}"})
                assert e.value.status == 403
                with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                    await s.ws_connect(url + "ws", origin="http://evil.example")
                assert e.value.status == 403
                async with s.ws_connect(url + "ws", origin=f"http://127.0.0.1:{port}") as ws:
                    assert (await ws.receive_json(timeout=5))["type"] == "hello"
                async with s.post(
                    url + "api/command",
                    json={"command": "land"},
                    headers={"Origin": "http://evil.example", "X-GCS-Token": TOKEN},
                ) as r:
                    assert r.status == 403
                assert commands == []
                async with s.post(
                    url + "api/command",
                    json={"command": "hold"},
                    headers={"Origin": f"http://localhost:{port}", "X-GCS-Token": TOKEN},
                ) as r:
                    assert r.status == 200
                assert [c for c, _ in commands] == ["hold"]
            assert await asyncio.to_thread(_raw_get, url, "", "1.0") == 403  # no Host at all (1.1 needs one)
            assert await asyncio.to_thread(_raw_get, url, f"Host: 127.0.0.1:{port}\r\n") == 200
            assert srv.refused_hosts == 4 * 4 + 2 + 1 + 1
            assert any("evil.example" in r and "refused" in r for r in refused)
        finally:
            await srv.stop()

    run(main())


@pytest.mark.parametrize(
    ("host", "bound", "extra", "ok"),
    [
        ("127.0.0.1", "127.0.0.1", (), True),
        ("::1", "127.0.0.1", (), True),
        ("127.0.0.1", "localhost", (), True),
        ("192.168.1.7", "127.0.0.1", (), False),
        ("192.168.1.7", "0.0.0.0", (), True),  # every interface: any IP literal, no DNS name
        ("fe80::1", "::", (), True),
        ("pilot-laptop", "0.0.0.0", (), False),
        ("Pilot-Laptop.", "0.0.0.0", ("pilot-laptop",), True),
        ("10.0.0.5", "10.0.0.5", (), True),
        ("10.0.0.6", "10.0.0.5", (), False),
        ("", "127.0.0.1", (), False),
    ],
)
def test_host_check(host, bound, extra, ok):
    from gcs.web.server import host_allowed

    assert host_allowed(host, bound, extra) is ok


@pytest.mark.parametrize(
    ("authority", "host"),
    [
        ("127.0.0.1:8080", "127.0.0.1"),
        ("[::1]:8080", "::1"),
        ("localhost", "localhost"),
        ("http://evil.example:80", "evil.example"),
        ("https://a.b/c", "a.b"),
        ("::1", ""),
        ("a:b", ""),
    ],
)
def test_hostname_of(authority, host):
    from gcs.web.server import hostname_of

    assert hostname_of(authority) == host


def test_a_server_on_every_interface_takes_this_machines_name():
    import socket

    async def main():
        srv = WebServer("0.0.0.0", 0, dict)
        url = await srv.start()
        try:
            async with aiohttp.ClientSession() as s:
                base = f"http://127.0.0.1:{srv.port}/api/status"
                for host, status in (
                    (f"{socket.gethostname()}:{srv.port}", 200),
                    (f"10.1.2.3:{srv.port}", 200),
                    (f"evil.example:{srv.port}", 403),
                ):
                    async with s.get(base, headers={"Host": host}) as r:
                        assert r.status == status, host
            assert url.startswith("http://0.0.0.0:")
        finally:
            await srv.stop()

    run(main())
