"""Strangers on a vehicle's link (real UDP on 127.0.0.1, pymavlink peers in threads, the
station's Link and Router in this asyncio loop): a packet with a vehicle's system id
from another address never takes the vehicle over, and a flood of senders never
displaces a vehicle from the link's peers (gcs.mavlink.peers).
"""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from mavpeer import Peer

from gcs.mavlink.commands import send_command_long
from gcs.mavlink.link import Link, LinkConfig, mavlink, open_link
from gcs.mavlink.peers import MAX_REPORTED_SOURCES
from gcs.mavlink.router import Router
from gcs.mavlink.signing import setup_link

KEY = bytes(range(32))
WRONG = bytes(reversed(range(32)))


def run(coro, timeout: float = 30.0):
    async def bounded():
        async with asyncio.timeout(timeout):
            return await coro

    return asyncio.run(bounded())


async def until(pred, timeout: float = 3.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.005)


def _local(peer: Peer, x: float, t_ms: int) -> None:
    peer.send(peer.mav.local_position_ned_encode(t_ms, x, -x, -3.0, 0.0, 0.0, 0.0))


def _address(peer: Peer) -> tuple[str, int]:
    return ("127.0.0.1", peer.conn.port.getsockname()[1])


async def _station(url: str = "udpin:127.0.0.1:0", **cfg) -> tuple[Link, Router, list]:
    link = await open_link(url, LinkConfig(**cfg))
    router = Router()
    events: list = []
    link.on_sender_event(events.append)
    return link, router, events


def _commands(peer: Peer) -> list:
    return [m for m in peer.of_type("COMMAND_LONG") if m.command == mavlink.MAV_CMD_NAV_LAND]


def test_unsigned_intruder_with_a_vehicles_sysid_takes_nothing_over():
    """Unsigned: vehicle 3 binds with its first HEARTBEAT; an intruder sending HEARTBEAT
    and positions 40 m away with sysid 3 from another port is ignored (its positions
    never reach the telemetry, the station's command and heartbeat go to the vehicle
    only), counted, and reported once."""

    async def main():
        link, router, events = await _station()
        tel = router.add_vehicle(link, 3)
        url = f"udpout:127.0.0.1:{link.local_address[1]}"
        vehicle, intruder = Peer(url, sysid=3), Peer(url, sysid=3)
        try:
            vehicle.heartbeat()
            await until(lambda: tel.heartbeat is not None, what="vehicle heartbeat")
            _local(vehicle, 1.0, 100)
            await until(lambda: tel.local_position is not None, what="vehicle position")
            for k in range(50):
                intruder.heartbeat()
                _local(intruder, 40.0, 1000 + k)
            _local(vehicle, 1.5, 200)
            await until(lambda: link.counters.foreign_dropped >= 100, what="intruder packets dropped")
            await until(lambda: tel.local_position.x == 1.5, what="the vehicle's next position")
            assert tel.local_position.x == 1.5  # never 40
            assert link.udp_peers == [_address(vehicle)]
            spoofs = [e for e in events if e.kind == "spoof-ignored"]
            assert len(spoofs) == 1 and spoofs[0].sysid == 3 and spoofs[0].address == _address(intruder)
            # what the station sends for vehicle 3, targeted or not, goes to the vehicle only
            await send_command_long(link, 3, mavlink.MAV_CMD_NAV_LAND)
            router.send_heartbeat()
            await until(lambda: _commands(vehicle) and vehicle.of_type("HEARTBEAT"), what="vehicle gets both")
            await asyncio.sleep(0.2)
            assert not _commands(intruder) and not intruder.of_type("HEARTBEAT")
            snap = link.senders.snapshot()
            assert snap["dropped_foreign"] == link.counters.foreign_dropped >= 100
            assert snap["top_dropping_sources"][0]["address"].endswith(f":{_address(intruder)[1]}")
        finally:
            await router.stop()
            await link.aclose()
            vehicle.close()
            intruder.close()

    run(main())


def test_unsigned_vehicle_moves_only_when_the_operator_allows_it():
    """A vehicle whose address changes (its old one silent): refused by default, accepted
    with allow_address_change after the old address was silent 2 s (an event)."""

    async def main():
        for allow in (False, True):
            link, router, events = await _station(allow_address_change=allow)
            tel = router.add_vehicle(link, 3)
            url = f"udpout:127.0.0.1:{link.local_address[1]}"
            old, new = Peer(url, sysid=3), Peer(url, sysid=3)
            try:
                old.heartbeat()
                await until(lambda: tel.heartbeat is not None, what="heartbeat")
                await asyncio.sleep(2.1)
                new.heartbeat()
                _local(new, 7.0, 500)
                if allow:
                    await until(lambda: link.udp_peers == [_address(new)], what="moved")
                    await until(lambda: tel.local_position is not None, what="position from the new address")
                    assert [e.kind for e in events] == ["address-change"]
                else:
                    await until(lambda: link.counters.foreign_dropped == 2, what="dropped")
                    assert link.udp_peers == [_address(old)] and tel.local_position is None
                    assert [e.kind for e in events] == ["spoof-ignored"]
            finally:
                await router.stop()
                await link.aclose()
                old.close()
                new.close()

    run(main())


def test_signed_vehicle_binds_by_signature_and_moves_only_with_one():
    """Signing required: unsigned and wrongly signed packets never bind (the parser drops
    them); the vehicle binds with its first signed packet; a signed packet from a new
    address moves it (address-change event), after which commands go there."""

    async def main():
        link, router, events = await _station()
        setup_link(link, KEY, require=True)
        tel = router.add_vehicle(link, 3)
        url = f"udpout:127.0.0.1:{link.local_address[1]}"
        unsigned, wrong, vehicle, moved = (Peer(url, sysid=3) for _ in range(4))
        wrong.conn.setup_signing(WRONG, sign_outgoing=True)
        for p in (vehicle, moved):
            p.conn.setup_signing(KEY, sign_outgoing=True)
        try:
            for _ in range(5):
                unsigned.heartbeat()
                wrong.heartbeat()
            await asyncio.sleep(0.3)
            assert link.udp_peers == [] and tel.heartbeat is None
            vehicle.heartbeat()
            await until(lambda: link.udp_peers == [_address(vehicle)], what="bound by signature")
            unsigned.heartbeat()
            moved.heartbeat()
            await until(lambda: link.udp_peers == [_address(moved)], what="moved by signature")
            assert [e.kind for e in events] == ["address-change"]
            await send_command_long(link, 3, mavlink.MAV_CMD_NAV_LAND)
            await until(lambda: _commands(moved), what="command at the new address")
            assert not _commands(vehicle) and not _commands(unsigned) and not _commands(wrong)
        finally:
            await router.stop()
            await link.aclose()
            for p in (unsigned, wrong, vehicle, moved):
                p.close()

    run(main())


def _flood(port: int, n_ports: int, payloads: list[bytes]) -> None:
    """Send each payload from ``n_ports`` distinct source ports."""
    socks = []
    try:
        for _ in range(n_ports):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        for s in socks:
            for b in payloads:
                s.sendto(b, ("127.0.0.1", port))
    finally:
        for s in socks:
            s.close()


def _heartbeat_bytes(sysid: int) -> bytes:
    class Out:
        def write(self, b):
            self.b = bytes(b)

    out = Out()
    mav = mavlink.MAVLink(out, srcSystem=sysid, srcComponent=1)
    mav.send(mav.heartbeat_encode(2, 12, 0, 0, 4))
    return out.b


def test_a_flood_of_400_senders_never_displaces_the_vehicle():
    """Signing on: one-byte datagrams and unsigned HEARTBEATs with the vehicle's and
    other system ids from 400 source ports. The vehicle stays the link's only peer and
    keeps getting the station's heartbeat; the table of strangers stays bounded."""

    async def main():
        for signed in (True, False):
            link, router, events = await _station()
            if signed:
                setup_link(link, KEY, require=True)
            tel = router.add_vehicle(link, 1)
            port = link.local_address[1]
            vehicle = Peer(f"udpout:127.0.0.1:{port}", sysid=1)
            if signed:
                vehicle.conn.setup_signing(KEY, sign_outgoing=True)
            try:
                vehicle.heartbeat()
                await until(lambda: tel.heartbeat is not None, what="vehicle heartbeat")
                payloads = [b"\xfd", _heartbeat_bytes(1), _heartbeat_bytes(9)]
                await asyncio.to_thread(_flood, port, 400, payloads)
                await until(
                    lambda: link.counters.bytes_received >= 400 * sum(map(len, payloads)), 5.0, "the flood read"
                )
                assert link.udp_peers == [_address(vehicle)]
                assert len(link.senders.strangers) <= 64
                n = len(vehicle.of_type("HEARTBEAT"))
                router.send_heartbeat()
                await until(lambda: len(vehicle.of_type("HEARTBEAT")) > n, what="station heartbeat at the vehicle")
                if not signed:  # the unsigned heartbeats of sysid 1 were ignored, reported, capped
                    assert link.counters.foreign_dropped == 400
                    kinds = [e.kind for e in events]
                    assert kinds.count("spoof-ignored") == MAX_REPORTED_SOURCES and kinds.count("spoof-sources") == 1
            finally:
                await router.stop()
                await link.aclose()
                vehicle.close()

    run(main())


@pytest.mark.slow
@pytest.mark.xdist_group("flights-1")
def test_unsigned_flight_ignores_an_intruder_speaking_for_drone_3(tmp_path):
    """A real unsigned flight (`gcs fly`, five mock processes): from the hand-over on, an
    intruder process sends HEARTBEAT, ATTITUDE and positions 50 m away with drone 3's
    sysid to drone 3's station port, 400 packets/s. The flight completes with a clean
    TATD, drone 3's recorded state never leaves the formation, the source is reported
    once and its packets counted in summary.json; the flight started with the
    `unsigned` warning."""
    import json
    import subprocess
    import sys

    import numpy as np
    from flights import ROOT, start_gcs, wait_for_line

    sys.path.insert(0, str(ROOT / "tools"))
    import fault_matrix as fm
    from test_signing import INTRUDER

    from gcs.mission import load_mission
    from gcs.station.dryrun import mock_vehicles

    base = fm.short_mission(tmp_path)
    m = load_mission(base)
    mocks = fm.start_mocks(m)
    intruder = None
    try:
        port3 = int(mocks.connections[2].rsplit(":", 1)[1])
        real = fm.write_mission(tmp_path / "real.yaml", base, {"vehicles": mock_vehicles(m, mocks.connections)})
        out = tmp_path / "flight"
        p = start_gcs("fly", str(real), "--out", str(out), cwd=tmp_path)
        try:
            lines = wait_for_line(p, "formation controller in command", 120)
            intruder = subprocess.Popen([sys.executable, "-c", INTRUDER, str(port3), "3", ""])
            rest, _ = p.communicate(timeout=180)
        finally:
            if p.poll() is None:
                p.kill()
    finally:
        if intruder is not None:
            intruder.kill()
            intruder.wait()
        mocks.stop()
    text = "".join(lines) + rest
    assert p.returncode == 0, text[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "completed" and s["figures"]["tatd_3d_m"] < fm.DEGRADED_TATD
    kinds = [e["kind"] for e in s["events"]]
    assert kinds[:2] == ["plan", "unsigned"], kinds
    spoofs = [e for e in s["events"] if e["kind"] == "spoof-ignored"]
    assert len(spoofs) == 1 and spoofs[0]["vehicle"] == 3, spoofs
    assert s["senders"][mocks.connections[2]]["dropped_foreign"] > 1000
    assert all(s["senders"][c]["dropped_foreign"] == 0 for i, c in enumerate(mocks.connections) if i != 2)
    x3 = np.load(out / "flight.npz")["x"][:, 2]
    ok = np.all(np.isfinite(x3), axis=1)
    assert np.max(np.abs(x3[ok][:, [0, 3]])) < 10
    n, bad = fm.protected_commands(out / "flight.tlog")
    assert n > 0 and not bad


def test_a_vehicle_speaking_for_another_bound_vehicle_is_ignored():
    """Two vehicles on one link: vehicle 1's address sending with vehicle 2's sysid is
    ignored and reported like any stranger, and both vehicles keep their telemetry."""

    async def main():
        link, router, events = await _station()
        tel1, tel2 = router.add_vehicle(link, 1), router.add_vehicle(link, 2)
        url = f"udpout:127.0.0.1:{link.local_address[1]}"
        v1, v2 = Peer(url, sysid=1), Peer(url, sysid=2)
        try:
            v1.heartbeat()
            v2.heartbeat()
            await until(lambda: tel1.heartbeat is not None and tel2.heartbeat is not None, what="heartbeats")
            v1.send(v1.mav.local_position_ned_encode(100, 5.0, 5.0, -1.0, 0, 0, 0))
            impostor = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
            v1.raw(bytes(impostor.local_position_ned_encode(100, 40.0, 40.0, -1.0, 0, 0, 0).pack(impostor)))
            _local(v2, 2.0, 100)
            await until(lambda: tel1.local_position is not None and tel2.local_position is not None, what="positions")
            await until(lambda: link.counters.foreign_dropped == 1, what="the impostor packet dropped")
            assert tel2.local_position.x == 2.0 and tel1.local_position.x == 5.0
            assert [(e.kind, e.sysid) for e in events] == [("spoof-ignored", 2)]
            assert sorted(link.udp_peers) == sorted([_address(v1), _address(v2)])
        finally:
            await router.stop()
            await link.aclose()
            v1.close()
            v2.close()

    run(main())
