"""Tlog writer: format, durability under SIGKILL, disk full, short writes, and reading
back with pymavlink's mavutil and its mavlogdump.py script (real subprocesses)."""

from __future__ import annotations

import asyncio
import json
import logging
import os
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pymavlink
import pytest
from mavpeer import Peer

import gcs
from gcs.mavlink.commands import arm
from gcs.mavlink.link import Link, mavlink, mavutil
from gcs.mavlink.tlog import TlogWriter, encode_record, read_tlog

REPO = Path(gcs.__file__).resolve().parent.parent


def pymavlink_tool(name: str) -> list[str]:
    """Command line that runs one of pymavlink's tools (``mavlogdump.py``, ``mavloss.py``)."""
    script = Path(pymavlink.__file__).parent / "tools" / name
    if script.exists():
        return [sys.executable, str(script)]
    found = shutil.which(name)
    if found is None:
        pytest.fail(f"{name} is shipped with pymavlink but was not found")
    return [found]


def mavlogdump() -> list[str]:
    """Command line that runs pymavlink's mavlogdump.py."""
    return pymavlink_tool("mavlogdump.py")


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


def record_boundaries(path: Path) -> list[int]:
    """Walk the file record by record (8-byte time + MAVLink packet); return the record
    start offsets. Fails if the file does not end exactly on a record boundary."""
    data = path.read_bytes()
    offsets, ofs = [], 0
    while ofs < len(data):
        assert len(data) - ofs >= 8 + 3, f"partial record header at {ofs}"
        marker, plen = data[ofs + 8], data[ofs + 9]
        if marker == 0xFD:
            n = plen + 12 + (13 if data[ofs + 10] & 1 else 0)
        else:
            assert marker == 0xFE, f"no MAVLink marker at {ofs + 8}"
            n = plen + 8
        assert ofs + 8 + n <= len(data), f"partial record at {ofs} (file ends at {len(data)})"
        offsets.append(ofs)
        ofs += 8 + n
    return offsets


def system_time(mav, i: int):
    return mav.system_time_encode(1_700_000_000_000_000 + i, i)


# -- format ---------------------------------------------------------------------------
def test_records_read_back_with_timestamps(tmp_path):
    path = tmp_path / "a.tlog"
    mav = mavlink.MAVLink(None, 1, 1)
    t0 = 1_765_000_000.123456
    with TlogWriter(path) as w:
        for i in range(100):
            buf = system_time(mav, i).pack(mav)
            mav.seq = (mav.seq + 1) % 256
            assert w.write(buf, t0 + i * 0.01)
        assert w.stats.records == 100 and w.stats.errors == 0
    got = list(read_tlog(path))
    assert [m.time_boot_ms for _, m in got] == list(range(100))
    for i, (t, m) in enumerate(got):
        usec = int((t0 + i * 0.01) * 1e6) & ~3
        assert t == pytest.approx(usec * 1e-6, abs=1e-6)
        assert m._timestamp == t
    # the same through mavutil directly
    conn = mavutil.mavlink_connection(str(path))
    first = conn.recv_match(type="SYSTEM_TIME")
    assert first.time_boot_ms == 0 and first._timestamp == pytest.approx(t0, abs=5e-6)
    conn.close()
    # header is big-endian microseconds with the two low bits clear
    raw = path.read_bytes()
    (usec,) = struct.unpack(">Q", raw[:8])
    assert usec == int(t0 * 1e6) & ~3 and usec & 3 == 0
    assert raw[8] == 0xFD
    assert encode_record(b"\xfd", 1.0) == struct.pack(">Q", 1_000_000) + b"\xfd"


def test_append_mode_keeps_existing_records(tmp_path):
    path = tmp_path / "b.tlog"
    mav = mavlink.MAVLink(None, 1, 1)
    for k in range(2):
        with TlogWriter(path) as w:
            w.write_message(_packed(mav, system_time(mav, k)), 1_765_000_000.0 + k)
    assert [m.time_boot_ms for _, m in read_tlog(path)] == [0, 1]
    with TlogWriter(path, truncate=True) as w:
        pass
    assert path.stat().st_size == 0 and list(read_tlog(path)) == []


def _packed(mav, msg):
    msg.pack(mav)
    return msg


# -- durability -------------------------------------------------------------------------
CHILD = textwrap.dedent(
    """
    import sys, time
    from gcs.mavlink.link import mavlink
    from gcs.mavlink.tlog import TlogWriter
    w = TlogWriter(sys.argv[1], truncate=True)
    mav = mavlink.MAVLink(None, 1, 1)
    i = 0
    while True:
        m = mav.system_time_encode(int(time.time() * 1e6), i)
        w.write(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        if i % 200 == 0:
            print(i, flush=True)   # records 0..i are written
        i += 1
    """
)


def test_sigkill_mid_stream_leaves_every_record_readable(tmp_path):
    path = tmp_path / "killed.tlog"
    script = tmp_path / "writer.py"
    script.write_text(CHILD)
    with subprocess.Popen(
        [sys.executable, str(script), str(path)], stdout=subprocess.PIPE, env=child_env(), text=True
    ) as proc:
        try:
            last_reported = -1
            deadline = time.monotonic() + 10
            while last_reported < 3000:
                line = proc.stdout.readline()
                assert line, "writer died early"
                last_reported = int(line)
                assert time.monotonic() < deadline
            proc.send_signal(signal.SIGKILL)  # while it keeps writing
            proc.wait(5)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == -signal.SIGKILL

    offsets = record_boundaries(path)  # no partial record at the end
    n = len(offsets)
    assert n > last_reported

    # pymavlink's reader: every record, in order, none corrupt
    seen = [(t, m) for t, m in read_tlog(path, include_bad=True)]
    assert [m.get_type() for _, m in seen] == ["SYSTEM_TIME"] * n
    assert [m.time_boot_ms for _, m in seen] == list(range(n))
    times = [t for t, _ in seen]
    assert times == sorted(times) and abs(times[-1] - time.time()) < 60

    # mavlogdump.py as a real subprocess, JSON output
    out = subprocess.run(
        [*mavlogdump(), "--format", "json", str(path)], capture_output=True, text=True, timeout=60, check=True
    ).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert [r["data"]["time_boot_ms"] for r in rows] == list(range(n))
    assert all(r["meta"]["type"] == "SYSTEM_TIME" for r in rows)
    assert rows[-1]["meta"]["timestamp"] == pytest.approx(times[-1], abs=1e-5)


def test_disk_full_warns_once_and_keeps_going(caplog):
    mav = mavlink.MAVLink(None, 1, 1)
    buf = system_time(mav, 0).pack(mav)
    with caplog.at_level(logging.WARNING, logger="gcs.mavlink.tlog"):
        w = TlogWriter("/dev/full")
        results = [w.write(buf) for _ in range(50)]
        w.close()
    assert results == [False] * 50
    st = w.stats
    assert (st.records, st.errors) == (0, 50) and "No space" in (st.last_error or "")
    warnings = [r for r in caplog.records if r.name == "gcs.mavlink.tlog"]
    assert len(warnings) == 1 and "/dev/full" in warnings[0].getMessage()
    assert w.write(buf) is False  # closed: still no exception


SHORT = textwrap.dedent(
    """
    import resource, signal, sys
    from gcs.mavlink.link import mavlink
    from gcs.mavlink.tlog import TlogWriter
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))   # the 'disk' fills at 1000 bytes
    w = TlogWriter(sys.argv[1], truncate=True)
    mav = mavlink.MAVLink(None, 1, 1)
    ok = 0
    for i in range(100):
        m = mav.system_time_encode(1, 0x80000000 | i)  # full 12-byte payload (no zero truncation)
        ok += w.write(m.pack(mav), 1765000000.0 + i)
        mav.seq = (mav.seq + 1) % 256
    print(ok, w.stats.errors)
    """
)


def test_short_write_at_full_disk_leaves_no_partial_record(tmp_path):
    path = tmp_path / "short.tlog"
    script = tmp_path / "short.py"
    script.write_text(SHORT)
    out = subprocess.run(
        [sys.executable, str(script), str(path)],
        capture_output=True,
        text=True,
        env=child_env(),
        timeout=30,
        check=True,
    )
    ok, errors = map(int, out.stdout.split())
    record_len = 8 + 12 + 12  # header + MAVLink 2 framing + SYSTEM_TIME payload (12 bytes)
    assert 1000 % record_len != 0  # one record straddles the limit: a short write
    assert ok == 1000 // record_len and errors == 100 - ok
    assert path.stat().st_size == ok * record_len  # the straddling record was cut back
    assert len(record_boundaries(path)) == ok
    assert [m.time_boot_ms & 0xFFFF for _, m in read_tlog(path)] == list(range(ok))


SHORT_BATCH = textwrap.dedent(
    """
    import json, resource, signal, sys
    from gcs.mavlink.link import mavlink
    from gcs.mavlink.tlog import TlogWriter
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))   # the 'disk' fills at 1000 bytes
    w = TlogWriter(sys.argv[1], truncate=True)
    mav = mavlink.MAVLink(None, 1, 1)
    batch = []
    for i in range(40):
        m = mav.system_time_encode(1, 0x80000000 | i)
        batch.append((m.pack(mav), 1765000000.0 + i))
        mav.seq = (mav.seq + 1) % 256
    first = w.write_many(batch[:20])      # 640 bytes: fits
    second = w.write_many(batch[20:])     # straddles the limit: a short write
    third = w.write_many(batch[:5])       # the disk is full: nothing
    st = w.stats
    print(json.dumps([first, second, third, st.records, st.errors, st.failing, st.outages]))
    """
)


def test_batched_write_keeps_the_whole_records_of_a_short_write(tmp_path):
    """write_many is one os.write; when it is cut short, the records that fit whole
    stay, the straddling one is cut back, the rest are counted lost."""
    path = tmp_path / "batch.tlog"
    script = tmp_path / "batch.py"
    script.write_text(SHORT_BATCH)
    out = subprocess.run(
        [sys.executable, str(script), str(path)],
        capture_output=True,
        text=True,
        env=child_env(),
        timeout=30,
        check=True,
    )
    first, second, third, records, errors, failing, outages = json.loads(out.stdout)
    record_len = 32
    fit = 1000 // record_len
    assert (first, second, third) == (20, fit - 20, 0)
    assert (records, errors, failing, outages) == (fit, 40 - fit + 5, True, 1)
    assert path.stat().st_size == fit * record_len
    assert [m.time_boot_ms & 0xFFFF for _, m in read_tlog(path)] == list(range(fit))
    assert [t for t, _ in read_tlog(path)] == pytest.approx([1765000000.0 + i for i in range(fit)])


def test_concurrent_writers_never_interleave(tmp_path):
    path = tmp_path / "threads.tlog"
    w = TlogWriter(path)

    def writer(sysid: int):
        mav = mavlink.MAVLink(None, sysid, 1)
        for i in range(500):
            w.write(system_time(mav, i).pack(mav))
            mav.seq = (mav.seq + 1) % 256

    threads = [threading.Thread(target=writer, args=(s,)) for s in (1, 2, 3, 4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    w.close()
    got = list(read_tlog(path, include_bad=True))
    assert len(got) == 2000 and all(m.get_type() == "SYSTEM_TIME" for _, m in got)
    for s in (1, 2, 3, 4):
        assert [m.time_boot_ms for _, m in got if m.get_srcSystem() == s] == list(range(500))


# -- the link logs every packet in and out ------------------------------------------------------
def test_link_logs_packets_in_and_out(tmp_path):
    path = tmp_path / "link.tlog"

    async def main():
        tlog = TlogWriter(path)
        link = Link("udpin:127.0.0.1:0", tlog=tlog).start()
        peer = Peer(f"udpout:127.0.0.1:{link.local_address[1]}", sysid=1)
        try:
            peer.heartbeat()
            peer.attitude(0.1, t_ms=7)
            await link.wait_message(["ATTITUDE"], timeout=3.0)
            res = await arm(link, 1, timeout=0.5)
            assert res.accepted
        finally:
            await link.aclose()
            peer.close()
            tlog.close()

    t_start = time.time()
    asyncio.run(main())
    got = list(read_tlog(path))
    by = [(m.get_srcSystem(), m.get_type()) for _, m in got]
    assert (1, "HEARTBEAT") in by and (1, "ATTITUDE") in by and (1, "COMMAND_ACK") in by
    assert (255, "COMMAND_LONG") in by  # what the station sent
    assert all(t_start - 1 < t < time.time() + 1 for t, _ in got)


def test_batch_on_several_links_is_logged_once_before_it_is_sent(tmp_path):
    """send_all: the packets of two links go to their peers, their records are in the
    shared tlog with one stamp (the batch's, taken before the first send), in order;
    a link without a peer yet sends nothing and logs nothing."""
    from gcs.mavlink.commands import send_attitude_target
    from gcs.mavlink.link import SendBatch

    path = tmp_path / "batch.tlog"

    async def main():
        tlog = TlogWriter(path)
        links = [Link("udpin:127.0.0.1:0", tlog=tlog).start() for _ in range(3)]
        peers = [Peer(f"udpout:127.0.0.1:{link.local_address[1]}", sysid=i + 1) for i, link in enumerate(links[:2])]
        try:
            for p in peers:
                p.heartbeat()
            deadline = time.monotonic() + 3.0
            while not all(link.udp_peers for link in links[:2]):
                assert time.monotonic() < deadline, "peer addresses"
                await asyncio.sleep(0.005)
            t_before = time.time()
            with SendBatch() as batch:
                for rep in range(3):
                    for i, link in enumerate(links):
                        send_attitude_target(link, i + 1, (1.0, 0.0, 0.0, 0.0), 0.1 * (rep + 1), batch=batch)
                assert len(batch) == 9  # nothing sent before the block ends
                assert all(link.counters.messages_sent == 0 for link in links)
            t_after = time.time()
            assert [link.counters.messages_sent for link in links] == [3, 3, 0]
            assert links[2].counters.sends_without_peer == 3
            deadline = time.monotonic() + 3.0
            while not all(len(p.of_type("SET_ATTITUDE_TARGET")) == 3 for p in peers):
                assert time.monotonic() < deadline, "3 setpoints at each peer"
                await asyncio.sleep(0.005)
            for p in peers:
                got = p.of_type("SET_ATTITUDE_TARGET")
                assert [round(m.thrust, 3) for m in got] == [0.1, 0.2, 0.3]
                assert [m.get_seq() for m in got] == sorted(m.get_seq() for m in got)
            return t_before, t_after
        finally:
            for link in links:
                await link.aclose()
            for p in peers:
                p.close()
            tlog.close()

    t_before, t_after = asyncio.run(main())
    out = [(t, m) for t, m in read_tlog(path) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert [(m.target_system, round(m.thrust, 3)) for _, m in out] == [
        (s, round(0.1 * (rep + 1), 3)) for rep in range(3) for s in (1, 2)
    ]
    assert len({t for t, _ in out}) == 1 and t_before - 1e-5 <= out[0][0] <= t_after + 1e-5


# -- standard tools read sane loss figures ---------------------------------------------------
def mavloss() -> list[str]:
    """Command line that runs pymavlink's mavloss.py (packet loss per sysid/compid)."""
    return pymavlink_tool("mavloss.py")


def loss_table(path: Path) -> dict[tuple[int, int], tuple[int, int]]:
    """pymavlink's mavloss.py on ``path``: {(sysid, compid): (packets, lost)}."""
    p = subprocess.run([*mavloss(), str(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    table = {}
    for line in p.stdout.splitlines():
        cols = line.split()
        if len(cols) == 5 and cols[-1].endswith("%") and cols[0].isdigit():
            table[(int(cols[0]), int(cols[1]))] = (int(cols[2]), int(cols[3]))
    assert table, p.stdout
    return table


def test_links_sharing_a_sequence_log_one_gap_free_sequence(tmp_path):
    """Three links with one SendSequence, sent on from the loop and two threads at once
    (single sends and batches over several links): pymavlink's mavloss.py reads the
    station's packets in the shared tlog without a gap, every packet is there once,
    and each peer gets its packets in number order (with gaps where the station spoke
    to another). With a counter per link the same log reads as mostly lost."""
    from gcs.mavlink.commands import send_attitude_target
    from gcs.mavlink.link import SendBatch, SendSequence

    n_each = 200

    async def fly(path: Path, shared: bool) -> list[list[int]]:
        tlog = TlogWriter(path)
        seq = SendSequence()
        links = [Link("udpin:127.0.0.1:0", tlog=tlog, sequence=seq if shared else None).start() for _ in range(3)]
        peers = [Peer(f"udpout:127.0.0.1:{link.local_address[1]}", sysid=i + 1) for i, link in enumerate(links)]
        try:
            for p in peers:
                p.heartbeat()
            deadline = time.monotonic() + 3.0
            while not all(link.udp_peers for link in links):
                assert time.monotonic() < deadline, "peer addresses"
                await asyncio.sleep(0.005)

            def batches() -> None:
                for _ in range(n_each):
                    with SendBatch() as batch:
                        for i in (0, 1):
                            send_attitude_target(links[i], i + 1, (1.0, 0.0, 0.0, 0.0), 0.5, batch=batch)

            def singles() -> None:
                for _ in range(n_each):
                    send_attitude_target(links[2], 3, (1.0, 0.0, 0.0, 0.0), 0.5)

            threads = [threading.Thread(target=batches), threading.Thread(target=singles)]
            for t in threads:
                t.start()
            for k in range(n_each):  # the event loop sends too (the heartbeat's way)
                links[k % 3].send(links[k % 3].mav.heartbeat_encode(6, 8, 0, 0, 4))
                if k % 20 == 0:
                    await asyncio.sleep(0)
            for t in threads:
                t.join()
            deadline = time.monotonic() + 5.0
            while sum(len(p.of_type("SET_ATTITUDE_TARGET")) for p in peers) < 3 * n_each:
                assert time.monotonic() < deadline, "every setpoint at its peer"
                await asyncio.sleep(0.01)
            return [[m.get_seq() for _, m in list(p.received) if m.get_srcSystem() == 255] for p in peers]
        finally:
            for link in links:
                await link.aclose()
            for p in peers:
                p.close()
            tlog.close()

    shared = tmp_path / "shared.tlog"
    seen = asyncio.run(fly(shared, True))
    table = loss_table(shared)
    assert table[(255, 190)] == (4 * n_each, 0), table  # 3 x n_each setpoints + n_each heartbeats
    for seqs in seen:  # in order on each link: every step forward, by less than a lap
        steps = [(b - a) % 256 for a, b in zip(seqs, seqs[1:], strict=False)]
        assert steps and all(0 < s < 256 for s in steps)
    assert any(s > 1 for seqs in seen for s in ((b - a) % 256 for a, b in zip(seqs, seqs[1:], strict=False)))

    apart = tmp_path / "per-link.tlog"
    asyncio.run(fly(apart, False))
    packets, lost = loss_table(apart)[(255, 190)]
    assert packets == 4 * n_each and lost > 10 * packets  # what a counter per link logged


@pytest.mark.slow
def test_a_dry_runs_tlog_reads_whole_and_without_loss_in_pymavlinks_tools(tmp_path):
    """A short five-vehicle dry run: mavlogdump.py parses every record of flight.tlog
    (as many messages as the file has records, none BAD_DATA) and pymavlink's
    mavloss.py finds under 1 % loss for every source: each vehicle's autopilot, the
    station's commands (255, 190) and its tick records (255, 26); so does mavutil's
    packet_loss() over the file.

    mavlogdump.py --show-loss reports loss only at each source's first message: that is
    pymavlink's mmap reader (mavutil.mavmmaplog, what mavlink_connection opens a tlog
    with), whose index scan posts the first message of every type and rewinds without
    resetting mav_loss / last_seq (at most 255 per source, whatever the flight; measured
    995 in all on this flight). mavloss.py counts in a message hook that the scan does
    not reach, and mavutil.mavlogfile does not scan."""
    import json as _json

    from flights import finish, short_mission, start_gcs

    from gcs.mavlink import tick_records

    mission = short_mission(tmp_path)
    out = tmp_path / "flight"
    p = start_gcs("fly", str(mission), "--dry-run", "--out", str(out), cwd=tmp_path)
    try:
        code, text = finish(p, 240)
    finally:
        p.kill()
    assert code == 0, text[-2000:]
    path = out / "flight.tlog"
    n_records = len(record_boundaries(path))
    dump = subprocess.run(
        [*mavlogdump(), "--format", "json", "--show-source", "--show-loss", str(path)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert dump.returncode == 0, dump.stderr[-2000:]
    msgs = []
    dumped: dict[tuple[int, int], int] = {}
    for line in dump.stdout.splitlines():
        if line.startswith("lost "):  # after the first message of a source only (docstring)
            assert msgs and dumped[msgs[-1]] == 1, f"{line} after message {len(msgs)} of {msgs[-1:]}"
            continue
        m = _json.loads(line)
        assert m["meta"]["type"] != "BAD_DATA", m
        src = (m["meta"]["srcSystem"], m["meta"]["srcComponent"])
        dumped[src] = dumped.get(src, 0) + 1
        msgs.append(src)
    assert len(msgs) == n_records
    table = loss_table(path)
    assert {s: n for s, (n, _) in table.items()} == dumped
    assert set(table) >= {(i, 1) for i in range(1, 6)} | {(255, 190), (255, tick_records.TICK_COMPONENT)}
    for src, (packets, lost) in table.items():
        assert packets > 100 and lost / (packets + lost) < 0.01, (src, packets, lost)
    plain = mavutil.mavlogfile(str(path))
    try:
        while plain.recv_msg() is not None:
            pass
        assert plain.mav_count == n_records and plain.packet_loss() < 1.0, (plain.mav_loss, plain.mav_count)
    finally:
        plain.close()
