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

    srv = WebServer("127.0.0.1", 0, lambda: {"type": "hello", "n": 2}, token=TOKEN, on_command=on_command,
                    on_refused=refused.append, **kw)
    url = await srv.start()
    return srv, url, commands, refused


def test_page_assets_and_status():
    async def main():
        srv, url, _, _ = await _server()
        try:
            async with aiohttp.ClientSession() as s:
                for path, kind in (("", "text/html"), ("static/app.js", "javascript"), ("static/style.css", "text/css")):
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
    p = subprocess.run(gcs_cmd("fly", str(WAYPOINTS), "--dry-run", "--web", bad), cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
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
