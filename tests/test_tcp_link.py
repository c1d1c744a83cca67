"""A TCP link whose peer goes away: logged once, reconnected quietly (pymavlink's own
reconnect prints a line on every attempt), and back when the peer is."""

from __future__ import annotations

import socket
import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

CHILD = textwrap.dedent("""
    import asyncio, sys, time, logging
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(name)s %(message)s")
    from gcs.mavlink.link import open_link
    async def main(port):
        link = await open_link(f"tcp:127.0.0.1:{port}")
        got = []
        link.subscribe(lambda rx: got.append(rx.msg.get_type()))
        print("OPEN", flush=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 6.0:
            await asyncio.sleep(0.1)
        print("HEARTBEATS", got.count("HEARTBEAT"), flush=True)
        link.close()
    asyncio.run(main(int(sys.argv[1])))
""")


def _heartbeat() -> bytes:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    return mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav)


@pytest.mark.timeout(60)
def test_lost_tcp_peer_is_logged_once_and_reconnected_quietly():
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        c, _ = srv.accept()
        c.sendall(_heartbeat())
        time.sleep(0.5)
        srv.close()  # the vehicle goes away: the port refuses connections for 2 s
        c.close()
        time.sleep(2.0)
        srv = socket.socket()
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        srv.settimeout(5.0)
        c, _ = srv.accept()  # it comes back: the link reconnects by itself
        for _ in range(5):
            c.sendall(_heartbeat())
            time.sleep(0.1)
        out, err = p.communicate(timeout=20)
    finally:
        p.kill()
        srv.close()
    assert "Attempting reconnect" not in out + err and "sleeping" not in out + err, out + err
    assert err.count("TCP connection lost") == 1 and "TCP connection back" in err, err
    heartbeats = int(out.split("HEARTBEATS")[1].split()[0])
    assert heartbeats >= 5, out
