"""Link, router and commands against real pymavlink peers over UDP/TCP on 127.0.0.1.

Every socket binds port 0 (pytest-xdist runs files in parallel); waits are bounded
polls on the condition, never fixed sleeps (except where silence IS the condition).
"""

from __future__ import annotations

import asyncio
import math
import random
import socket
import threading
import time

import pytest
from mavpeer import Peer, ack_accept

from gcs.mavlink.commands import (
    CommandRejected,
    CommandTimeout,
    arm,
    request_message_interval,
    send_attitude_target,
    send_command_long,
)
from gcs.mavlink.link import Link, LinkConfig, LinkError, mavlink, open_link
from gcs.mavlink.router import PACE_SLOT_S, Router, paced_groups, send_paced


def run(coro, timeout: float = 15.0):
    """Run one test coroutine with an overall bound."""

    async def bounded():
        async with asyncio.timeout(timeout):
            return await coro

    return asyncio.run(bounded())


async def until(pred, timeout: float = 3.0, what: str = "condition") -> None:
    """Poll ``pred`` every 5 ms until true; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.005)


def station_udpin() -> Link:
    """A station link listening on a free port of 127.0.0.1."""
    return Link("udpin:127.0.0.1:0")


def port_of(link: Link) -> int:
    return link.local_address[1]


# -- heartbeat ---------------------------------------------------------------------
def test_station_heartbeat_1hz_seen_by_peer_as_gcs():
    async def main():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        peer = Peer(f"udpin:127.0.0.1:{port}", sysid=1)  # the vehicle listens, the station sends first
        link = await open_link(f"udpout:127.0.0.1:{port}")
        router = Router()
        router.add_vehicle(link, 1)
        router.start()
        try:
            await until(lambda: len(peer.of_type("HEARTBEAT")) >= 3, timeout=4.5, what="3 station heartbeats")
            hbs = peer.of_type("HEARTBEAT")
            for hb in hbs:
                assert hb.type == mavlink.MAV_TYPE_GCS
                assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
                assert (hb.get_srcSystem(), hb.get_srcComponent()) == (255, 190)
                assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
            times = peer.times_of("HEARTBEAT")
            gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
            assert all(0.7 < g < 1.3 for g in gaps), gaps  # scheduling jitter under load
            assert (times[-1] - times[0]) / len(gaps) == pytest.approx(1.0, abs=0.1)
        finally:
            await router.stop()
            await link.aclose()
            peer.close()

    run(main())


def test_paced_groups_spread_sends_over_the_period_in_slots():
    assert paced_groups(1, 1.0) == (1, 1.0)
    assert paced_groups(5, 1.0) == (1, 0.2)  # one link per 0.2 s
    assert paced_groups(100, 1.0) == (2, 0.02)  # 50 slots of 20 ms, two links each
    assert paced_groups(50, 0.25) == (5, 0.25 / 12)  # 12 slots of >= 20 ms
    assert paced_groups(3, 0.01) == (3, 0.01)  # a period shorter than a slot: one group
    assert paced_groups(0, 1.0) == (1, 1.0)
    for n in range(1, 300):
        size, gap = paced_groups(n, 0.25)
        groups = -(-n // size)
        assert gap * groups <= 0.25 + 1e-12 and (gap >= PACE_SLOT_S or groups == 1)


def test_paced_sends_keep_their_rate_when_the_loop_is_blocked():
    """A loop blocked for 0.3 s at a time (as a busy station's is) delays the paced
    groups but does not stretch the round: each of 40 items is still sent about once per
    period, never more than a period plus the block apart."""

    async def main():
        sent: dict[int, list[float]] = {i: [] for i in range(40)}
        loop = asyncio.get_running_loop()

        def send(group):
            for i in group:
                sent[i].append(loop.time())

        task = asyncio.ensure_future(send_paced(lambda: list(range(40)), 0.5, send))
        t0 = loop.time()
        while loop.time() - t0 < 3.0:
            await asyncio.sleep(0.1)
            time.sleep(0.3)  # the loop is blocked
        task.cancel()
        for i, times in sent.items():
            gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
            assert len(times) >= 5, (i, times)  # 3 s at 0.5 s, some rounds late
            assert max(gaps) < 0.5 + 0.3 + 0.15, (i, gaps)

    run(main())


def test_heartbeats_to_many_links_are_paced_across_the_second():
    """Ten links (ten vehicles, one link each, as a dry run connects): every vehicle gets
    the station's heartbeat at 1 Hz, and the ten go out spread over the second, not as one
    burst that would hold the event loop when a command tick is due."""

    async def main():
        peers, links = [], []
        for sysid in range(1, 11):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            peers.append(Peer(f"udpin:127.0.0.1:{port}", sysid=sysid))
            links.append(await open_link(f"udpout:127.0.0.1:{port}"))
        router = Router()
        for sysid, link in enumerate(links, start=1):
            router.add_vehicle(link, sysid)
        router.start()
        try:
            await until(
                lambda: all(len(p.of_type("HEARTBEAT")) >= 3 for p in peers), timeout=4.5, what="3 heartbeats each"
            )
            for p in peers:
                times = p.times_of("HEARTBEAT")
                gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
                assert all(0.7 < g < 1.3 for g in gaps), gaps
            firsts = sorted(p.times_of("HEARTBEAT")[0] for p in peers)
            assert firsts[-1] - firsts[0] > 0.5, firsts  # spread: 0.1 s apart, link after link
        finally:
            await router.stop()
            for link in links:
                await link.aclose()
            for p in peers:
                p.close()

    run(main())


# -- routing ----------------------------------------------------------------------------
def test_two_vehicles_on_one_link_are_routed_to_their_own_telemetry():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router()
        v1 = router.add_vehicle(link, 1)
        v2 = router.add_vehicle(link, 2)
        router.start()
        url = f"udpout:127.0.0.1:{port_of(link)}"
        p1, p2 = Peer(url, sysid=1), Peer(url, sysid=2)
        try:
            for k in range(20):
                p1.attitude(roll=0.1, yaw=0.0, t_ms=10 * k)
                p2.attitude(roll=-0.2, yaw=1.0, t_ms=10 * k)
            p1.heartbeat(custom_mode=6 << 16)
            p2.heartbeat(custom_mode=4 << 16)
            await until(lambda: v1.counts.get("ATTITUDE") == 20 and v2.counts.get("ATTITUDE") == 20, what="40 ATTITUDE")
            await until(lambda: v1.heartbeat is not None and v2.heartbeat is not None, what="heartbeats")
            assert v1.attitude.roll == pytest.approx(0.1) and v1.attitude.yaw == 0.0
            assert v2.attitude.roll == pytest.approx(-0.2) and v2.attitude.yaw == pytest.approx(1.0)
            assert v1.heartbeat.custom_mode == 6 << 16 and v2.heartbeat.custom_mode == 4 << 16
            assert v1.stats().messages == 21 and v2.stats().messages == 21
            assert router.unknown_sysids() == []
            # replies are addressed: a command to vehicle 2 reaches only vehicle 2's socket
            res = await send_command_long(link, 2, mavlink.MAV_CMD_DO_SET_MODE, (1, 6), timeout=0.5)
            assert res.accepted and res.sysid == 2
            assert len(p2.of_type("COMMAND_LONG")) == 1
            assert p1.of_type("COMMAND_LONG") == []
            # and the station heartbeat reaches both
            await until(lambda: p1.of_type("HEARTBEAT") and p2.of_type("HEARTBEAT"), what="heartbeat to both")
        finally:
            await router.stop()
            await link.aclose()
            p1.close()
            p2.close()

    run(main())


def test_unknown_sysid_is_reported_not_adopted():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router()
        v1 = router.add_vehicle(link, 1)
        url = f"udpout:127.0.0.1:{port_of(link)}"
        known, stranger = Peer(url, sysid=1), Peer(url, sysid=7, compid=1)
        try:
            for _ in range(5):
                stranger.heartbeat()
                stranger.attitude(roll=0.5)
            known.attitude(roll=0.1, t_ms=1)
            await until(lambda: dict(router.unknown_sysids()).get(7) == 10, what="10 messages from sysid 7")
            await until(lambda: v1.attitude is not None, what="vehicle 1 attitude")
            assert [v.sysid for v in router.vehicles] == [1]
            with pytest.raises(KeyError):
                router.vehicle(7)
            (src,) = router.unknown_sources()
            assert (src.sysid, src.compid, src.count, src.first_type) == (7, 1, 10, "HEARTBEAT")
            assert v1.attitude.roll == pytest.approx(0.1)  # the stranger's 0.5 never leaked in
        finally:
            await router.stop()
            await link.aclose()
            known.close()
            stranger.close()

    run(main())


def test_loss_counted_from_sequence_gaps_across_wraparound():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router()
        v1 = router.add_vehicle(link, 1)
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=1)
        try:
            peer.mav.seq = 250
            for k in range(10):  # seq 250..255, 0..3: the wrap is not a loss
                peer.attitude(0.0, t_ms=k)
            await until(lambda: v1.stats().messages == 10, what="10 messages")
            assert v1.stats().lost == 0
            peer.mav.seq = (peer.mav.seq + 5) % 256  # skip 5
            for k in range(10):
                peer.attitude(0.0, t_ms=100 + k)
            peer.mav.seq = (peer.mav.seq + 3) % 256  # skip 3
            for k in range(5):
                peer.attitude(0.0, t_ms=200 + k)
            await until(lambda: v1.stats().messages == 25, what="25 messages")
            st = v1.stats()
            assert (st.lost, st.reordered) == (8, 0)
            assert st.loss_fraction == pytest.approx(8 / 33)
            assert st.rate_hz > 0 and st.last_heard_age_s < 1.0
        finally:
            await router.stop()
            await link.aclose()
            peer.close()

    run(main())


def test_garbage_bytes_do_not_crash_the_link():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router()
        v1 = router.add_vehicle(link, 1)
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=1)
        rng = random.Random(4)
        good = bytes(peer.mav.attitude_encode(1, 0.1, 0, 0, 0, 0, 0).pack(peer.mav))
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        garbage = [
            bytes(rng.randrange(256) for _ in range(200)),
            b"\xfd\xff" + bytes(20),  # v2 marker claiming 255 bytes, truncated
            b"\xfe\x09\x00",  # v1 marker, truncated
            bytes(bad_crc),
            b"\xfd" * 300,
            b"\xfd\x05\x08" + bytes(10),  # unknown incompat flag
        ] + [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280))) for _ in range(50)]
        try:
            sent = 0
            for g in garbage:
                peer.raw(g)  # from the vehicle's own socket: same parser stream
                peer.attitude(0.2, t_ms=10 + sent)  # a valid packet right after each
                sent += 1
            await until(lambda: v1.counts.get("ATTITUDE", 0) == sent, what=f"{sent} valid ATTITUDE")
            c = link.counters
            assert c.bad_packets + c.parse_errors >= len(garbage) - 10
            assert link.receiving and link.is_open
            assert v1.attitude.roll == pytest.approx(0.2)
            # random sysids out of garbage that happened to parse would be unknown, never vehicles
            assert [v.sysid for v in router.vehicles] == [1]
        finally:
            await router.stop()
            await link.aclose()
            peer.close()

    run(main())


def test_link_stays_up_when_the_peer_goes_silent():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router()
        v1 = router.add_vehicle(link, 1)
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=1)
        try:
            peer.heartbeat()
            await until(lambda: v1.heartbeat is not None, what="first heartbeat")
            await asyncio.sleep(0.6)  # silence is the condition under test
            assert v1.last_heard_age() >= 0.6 and link.is_open and link.receiving
            peer.attitude(0.3, t_ms=5)
            await until(lambda: v1.attitude is not None, what="message after silence")
        finally:
            await router.stop()
            await link.aclose()
            peer.close()

    run(main())


def test_bad_connection_strings_raise_link_error_naming_them():
    with pytest.raises(LinkError, match="udpin:127.0.0.1:notaport"):
        Link("udpin:127.0.0.1:notaport")
    with pytest.raises(LinkError, match="/dev/gcs-no-such-device"):
        Link("/dev/gcs-no-such-device,57600")
    with socket.socket() as s:  # a TCP port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(LinkError, match=f"tcp:127.0.0.1:{port}"):
        Link(f"tcp:127.0.0.1:{port}", LinkConfig(tcp_retries=0, tcp_reconnect_delay_s=0.0))


def test_udp_receive_buffer_raised():
    link = Link("udpin:127.0.0.1:0", LinkConfig(rcvbuf_bytes=4 << 20))
    try:
        with open("/proc/sys/net/core/rmem_max") as f:
            rmem_max = int(f.read())
        assert link.rcvbuf_bytes >= min(4 << 20, rmem_max)
    finally:
        link.close()


def test_concurrent_senders_get_distinct_sequence_numbers():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=1)
        try:
            peer.heartbeat()  # let the station learn the peer's address
            await until(lambda: link.udp_peers, what="peer address")

            def burst():
                for _ in range(200):
                    send_attitude_target(link, 1, (1.0, 0.0, 0.0, 0.0), 0.5)

            threads = [threading.Thread(target=burst) for _ in range(4)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            await until(lambda: len(peer.of_type("SET_ATTITUDE_TARGET")) == 800, what="800 setpoints")
            seqs = [m.get_seq() for m in peer.of_type("SET_ATTITUDE_TARGET")]
            counts = {s: seqs.count(s) for s in set(seqs)}
            # 800 consecutive sequence numbers: every value 0..255 three or four times
            assert set(counts.values()) <= {3, 4} and len(counts) == 256
            m = peer.of_type("SET_ATTITUDE_TARGET")[0]
            assert m.type_mask == 7 and m.thrust == pytest.approx(0.5)
            assert link.counters.messages_sent == 800
        finally:
            await link.aclose()
            peer.close()

    run(main())


def test_attitude_target_rejects_bad_setpoints():
    link = Link("udpin:127.0.0.1:0")
    try:
        with pytest.raises(ValueError, match="norm"):
            send_attitude_target(link, 1, (1.0, 0.1, 0.0, 0.0), 0.5)
        with pytest.raises(ValueError, match="thrust"):
            send_attitude_target(link, 1, (1.0, 0.0, 0.0, 0.0), 1.2)
        with pytest.raises(ValueError, match="THROTTLE_IGNORE"):
            send_attitude_target(link, 1, (1.0, 0.0, 0.0, 0.0), 0.5, type_mask=7 | 64)
        with pytest.raises(ValueError, match="finite"):
            send_attitude_target(link, 1, (float("nan"), 0.0, 0.0, 0.0), 0.5)
        # no peer yet on udpin: nothing is sent and nothing raises
        assert send_attitude_target(link, 1, (1.0, 0.0, 0.0, 0.0), 0.5) is False
        assert link.counters.sends_without_peer == 1
    finally:
        link.close()


# -- commands -----------------------------------------------------------------------------
def test_command_gets_its_ack():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=3)
        try:
            peer.heartbeat()
            await until(lambda: link.udp_peers, what="peer address")
            res = await arm(link, 3, timeout=0.5)
            assert res.accepted and res.attempts == 1 and res.name == "MAV_CMD_COMPONENT_ARM_DISARM"
            (cmd,) = peer.of_type("COMMAND_LONG")
            assert (cmd.command, cmd.param1, cmd.target_system, cmd.target_component) == (400, 1.0, 3, 1)
            assert (cmd.get_srcSystem(), cmd.get_srcComponent()) == (255, 190)
        finally:
            await link.aclose()
            peer.close()

    run(main())


def test_in_progress_ack_keeps_waiting_without_resending():
    def script(m):
        return [
            (0.0, mavlink.MAV_RESULT_IN_PROGRESS, 10),
            (0.3, mavlink.MAV_RESULT_IN_PROGRESS, 60),
            (0.6, mavlink.MAV_RESULT_ACCEPTED, 100),
        ]

    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=1, acks=script)
        try:
            peer.heartbeat()
            await until(lambda: link.udp_peers, what="peer address")
            res = await send_command_long(link, 1, mavlink.MAV_CMD_NAV_TAKEOFF, [0] * 7, timeout=0.25)
            assert res.accepted and res.progress == 60 and res.elapsed_s >= 0.55
            assert len(peer.of_type("COMMAND_LONG")) == 1  # waited 0.6 s > timeout without a re-send
        finally:
            await link.aclose()
            peer.close()

    run(main())


def test_command_without_ack_fails_after_retries_naming_vehicle_and_command():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=4, acks=lambda m: [])
        try:
            peer.heartbeat()
            await until(lambda: link.udp_peers, what="peer address")
            t0 = time.monotonic()
            with pytest.raises(CommandTimeout) as exc:
                await send_command_long(link, 4, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), retries=2, timeout=0.15)
            assert 0.4 < time.monotonic() - t0 < 1.5
            text = str(exc.value)
            assert "vehicle 4" in text and "MAV_CMD_COMPONENT_ARM_DISARM" in text and "3 attempt" in text
            assert exc.value.sysid == 4 and exc.value.command == 400
            await until(lambda: len(peer.of_type("COMMAND_LONG")) == 3, what="3 attempts at the peer")
            assert [c.confirmation for c in peer.of_type("COMMAND_LONG")] == [0, 1, 2]
        finally:
            await link.aclose()
            peer.close()

    run(main())


def test_rejected_command_raises_or_returns():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=2, acks=lambda m: [(0.0, mavlink.MAV_RESULT_DENIED, 0)])
        try:
            peer.heartbeat()
            await until(lambda: link.udp_peers, what="peer address")
            with pytest.raises(CommandRejected, match=r"vehicle 2: MAV_CMD_DO_SET_MODE .*MAV_RESULT_DENIED"):
                await send_command_long(link, 2, mavlink.MAV_CMD_DO_SET_MODE, (1, 6), timeout=0.5)
            res = await send_command_long(link, 2, mavlink.MAV_CMD_DO_SET_MODE, (1, 6), timeout=0.5, check=False)
            assert not res.accepted and res.result == mavlink.MAV_RESULT_DENIED
        finally:
            await link.aclose()
            peer.close()

    run(main())


def test_ack_from_another_vehicle_or_for_another_command_is_ignored():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        url = f"udpout:127.0.0.1:{port_of(link)}"
        other = Peer(url, sysid=9)
        target = Peer(url, sysid=1, acks=lambda m: [(0.3, mavlink.MAV_RESULT_ACCEPTED, 0)])
        try:
            target.heartbeat()
            await until(lambda: link.udp_peers, what="peer address")

            async def spoof():
                await asyncio.sleep(0.05)
                other.send(other.mav.command_ack_encode(400, mavlink.MAV_RESULT_DENIED, 0, 0, 255, 190))
                target.send(target.mav.command_ack_encode(176, mavlink.MAV_RESULT_DENIED, 0, 0, 255, 190))
                target.send(target.mav.command_ack_encode(400, mavlink.MAV_RESULT_DENIED, 0, 0, 254, 190))

            spoofer = asyncio.create_task(spoof())
            res = await arm(link, 1, timeout=1.0, retries=0)
            await spoofer
            assert res.accepted and res.attempts == 1
        finally:
            await link.aclose()
            other.close()
            target.close()

    run(main())


def test_request_message_interval():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        peer = Peer(f"udpout:127.0.0.1:{port_of(link)}", sysid=1)
        try:
            peer.heartbeat()
            await until(lambda: link.udp_peers, what="peer address")
            res = await request_message_interval(link, 1, mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0)
            assert res.accepted
            res = await request_message_interval(link, 1, "GLOBAL_POSITION_INT", 0.0)
            assert res.accepted
            a, b = peer.of_type("COMMAND_LONG")
            assert (a.command, a.param1, a.param2) == (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 20000.0)
            assert (b.param1, b.param2) == (33.0, -1.0)
        finally:
            await link.aclose()
            peer.close()

    run(main())


# -- TCP ------------------------------------------------------------------------------------
def test_tcp_link_routes_and_commands():
    async def main():
        peer = Peer("tcpin:127.0.0.1:0", sysid=1, acks=ack_accept)
        port = peer.conn.listen.getsockname()[1]
        link = await open_link(f"tcp:127.0.0.1:{port}")
        router = Router()
        v1 = router.add_vehicle(link, 1)
        router.start()
        try:
            await until(lambda: peer.of_type("HEARTBEAT"), what="station heartbeat over TCP")
            peer.attitude(0.25, t_ms=3)
            await until(lambda: v1.attitude is not None, what="attitude over TCP")
            assert v1.attitude.roll == pytest.approx(0.25)
            res = await arm(link, 1, timeout=0.5)
            assert res.accepted
        finally:
            await router.stop()
            await link.aclose()
            peer.close()

    run(main())


def test_station_tcp_server_accepts_a_vehicle():
    async def main():
        link = await open_link("tcpin:127.0.0.1:0")
        router = Router()
        v1 = router.add_vehicle(link, 1)
        try:
            peer = Peer(f"tcp:127.0.0.1:{port_of(link)}", sysid=1)
            peer.heartbeat()
            await until(lambda: v1.heartbeat is not None, what="heartbeat over tcpin")
            res = await arm(link, 1, timeout=0.5)
            assert res.accepted
            peer.close()
        finally:
            await router.stop()
            await link.aclose()

    run(main())


# -- the real mock vehicle (gcs.mock) -------------------------------------------------------------
def test_two_mock_vehicles_fly_through_one_link():
    """Station side against the project's mock vehicles: routing, ENU state, preflight,
    arm, takeoff with the PX4 AMSL altitude, setpoint stream, OFFBOARD."""
    from gcs.mavlink.geodesy import MissionOrigin
    from gcs.mavlink.profiles import profile_for
    from gcs.mock.config import DEFAULT_ORIGIN, MockConfig
    from gcs.mock.server import MockVehicle

    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router(origin=MissionOrigin(*DEFAULT_ORIGIN))
        tels = {s: router.add_vehicle(link, s) for s in (1, 2)}
        router.start()
        url = f"udpout:127.0.0.1:{port_of(link)}"
        homes = {1: (0.0, 0.0, 0.0), 2: (3.0, -2.0, 0.0)}
        mocks = [MockVehicle(MockConfig(sysid=s, connection=url, home=homes[s], seed=s)).start() for s in (1, 2)]
        try:
            await until(
                lambda: all(t.global_position and t.attitude and t.heartbeat for t in tels.values()),
                timeout=5.0,
                what="mock telemetry",
            )
            for s, t in tels.items():
                x = t.state_enu()
                assert x[[0, 3, 6]] == pytest.approx(homes[s], abs=0.05), s
                assert x[8] == pytest.approx(math.pi / 2, abs=0.01)  # the mocks face north
            assert router.unknown_sysids() == []
            tel = tels[1]
            prof = profile_for(tel.heartbeat.autopilot, "mock")
            assert await prof.preflight_checks(link, tel) == []
            assert (await prof.send(prof.arm(), link, 1)).accepted
            gp = tel.global_position
            home_amsl = gp.alt_m - gp.relative_alt_m
            assert (await prof.send(prof.takeoff(1.0, home_amsl), link, 1)).accepted
            await until(lambda: tel.state_enu()[6] > 0.9, timeout=5.0, what="climb to 1 m")
            assert tels[2].state_enu()[6] == pytest.approx(0.0, abs=0.05)  # vehicle 2 stayed on the ground
            # PX4 rule: > 1 s of setpoints above 2 Hz before OFFBOARD
            assert prof.needs_setpoints_before_offboard
            q_level_north = (1.0, 0.0, 0.0, 0.0)
            t_end = time.monotonic() + prof.setpoints.lead_time_s + 0.3
            while time.monotonic() < t_end:
                send_attitude_target(link, 1, q_level_north, prof.thrust.hover)
                await asyncio.sleep(0.02)
            res = await prof.send(prof.offboard_mode(), link, 1)
            assert res.accepted
            await until(lambda: prof.is_offboard(tel.heartbeat), timeout=2.5, what="OFFBOARD in HEARTBEAT")
            assert not prof.is_offboard(tels[2].heartbeat)
            assert tel.stats().lost == 0 and tel.stats().rate_hz > 10
        finally:
            for m in mocks:
                m.stop()
            await router.stop()
            await link.aclose()

    run(main(), timeout=25.0)
