"""The station's log clock: Unix times that advance exactly with time.monotonic()."""

from __future__ import annotations

import time

from gcs.mavlink.clock import UNIX_MINUS_MONOTONIC_S, unix_now, unix_of
from gcs.mavlink.link import mavlink
from gcs.mavlink.tlog import TlogWriter, read_tlog


def test_unix_now_is_monotonic_plus_one_fixed_offset() -> None:
    for _ in range(1000):
        a = time.monotonic()
        u = unix_now()
        b = time.monotonic()
        assert unix_of(a) <= u <= unix_of(b)
    assert unix_of(0.0) == UNIX_MINUS_MONOTONIC_S
    assert abs(unix_now() - time.time()) < 1.0  # this machine's wall clock has not stepped by a second


def test_tlog_records_default_to_the_station_clock(tmp_path) -> None:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    w = TlogWriter(tmp_path / "t.tlog")
    before = unix_now()
    w.write(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))
    after = unix_now()
    w.close()
    ((t, msg),) = list(read_tlog(tmp_path / "t.tlog"))
    assert msg.get_type() == "HEARTBEAT"
    assert before - 4e-6 <= t <= after  # the record's microseconds have their two low bits cleared


def test_every_link_stamps_time_boot_ms_from_one_station_clock() -> None:
    """Links opened 0.3 s apart give the same time_boot_ms (a tlog of five links used to
    carry five clocks in the station's SET_ATTITUDE_TARGETs)."""
    import asyncio

    from gcs.mavlink.clock import boot_ms
    from gcs.mavlink.link import open_link

    async def main() -> list[int]:
        a = await open_link("udpin:127.0.0.1:0")
        await asyncio.sleep(0.3)
        b = await open_link("udpin:127.0.0.1:0")
        try:
            return [a.time_boot_ms(), b.time_boot_ms(), boot_ms()]
        finally:
            a.close()
            b.close()

    ta, tb, tc = asyncio.run(main())
    assert ta <= tb <= tc and tc - ta < 50


def test_dry_run_ports_are_outside_the_ephemeral_range() -> None:
    """The station's dry-run ports are bound only after the mocks start: drawn below the
    kernel's ephemeral range, no unbound sender can be handed one meanwhile."""
    import socket

    from gcs.station.dryrun import _ephemeral_range, free_udp_ports

    lo, _ = _ephemeral_range()
    ports = free_udp_ports(20)
    assert len(set(ports)) == 20
    if lo > 20000 + 200:
        assert all(20000 <= p < lo for p in ports), ports
    for p in ports:  # each is free to bind now
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", p))
        s.close()
