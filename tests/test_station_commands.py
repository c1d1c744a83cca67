"""The command tick's fast path (issue 14): a team's attitude commands built in one
vectorized pass, checked and packed without pymavlink's message objects, and the tick
records framed from one structured array, against the per-vehicle reference path and
pymavlink's own bytes, with real parts (real links on 127.0.0.1, a real UDP peer).

* :func:`gcs.mavlink.frames.build_attitude_commands` equals
  :func:`gcs.mavlink.frames.build_attitude_command` per vehicle within 1e-12 over
  random, saturating and NaN inputs, and its protection holds (|roll|, |pitch| <=
  max_tilt, thrust within its limits);
* :class:`gcs.mavlink.commands.AttitudeTargetPacket` and the tick records are
  pymavlink's bytes, sequence numbers and all; a signing encoder gets pymavlink's path;
* :func:`gcs.station.fleet.send_inputs` on real links: what a UDP peer receives decodes
  to the reference commands, the heading demands integrate as before, and a bad command
  raises before any of the team's is queued.
"""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as pm

from gcs.mavlink import tick_records
from gcs.mavlink.commands import AttitudeTargetPacket, attitude_target_packets
from gcs.mavlink.frames import CommandShape, build_attitude_command, build_attitude_commands
from gcs.mavlink.link import Link, SendBatch
from gcs.mavlink.telemetry import VehicleTelemetry
from gcs.mission import load_mission
from gcs.model import VehicleModel
from gcs.protection import ProtectionLimits, ThrustMap
from gcs.station.fleet import FleetVehicle, advance_team, send_inputs

ROOT = Path(__file__).resolve().parents[1]


def _team(n: int, rng: np.random.Generator) -> tuple[list[VehicleModel], list[ThrustMap], list[ProtectionLimits]]:
    models = [VehicleModel(mass=float(rng.uniform(0.5, 2.5))) for _ in range(n)]
    maps = [
        ThrustMap(
            hover=float(rng.uniform(0.3, 0.7)),
            slope=None if i % 3 else float(rng.uniform(10, 30)),
            tilt_compensation=bool(i % 2),
        )
        for i in range(n)
    ]
    limits = [
        ProtectionLimits(
            max_tilt=float(rng.uniform(0.1, 0.7)), thrust_min=0.05 * (i % 2), thrust_max=0.9 + 0.1 * (i % 2)
        )
        for i in range(n)
    ]
    return models, maps, limits


def test_team_commands_equal_the_per_vehicle_builder_and_are_protected():
    rng = np.random.default_rng(14)
    n = 20
    models, maps, limits = _team(n, rng)
    shape = CommandShape.of(models, maps, limits)
    worst = 0.0
    for rep in range(200):
        u = rng.normal(size=(n, 4)) * [0.3, 0.3, 8.0, 1.0] * (3.0 if rep % 4 == 0 else 1.0)
        dem = rng.uniform(-4, 4, n)
        cur = rng.uniform(-4, 4, n)
        if rep % 5 == 0:  # NaN and inf entries: level, hover, fall-back headings
            u[rng.integers(0, n, 4), rng.integers(0, 4, 4)] = np.nan
            u[rng.integers(0, n, 2), rng.integers(0, 3, 2)] = np.inf
            dem[rng.integers(0, n, 2)] = np.nan
            cur[rng.integers(0, n, 2)] = np.nan
        q, thrust, roll, pitch, yaw = build_attitude_commands(u, dem, cur, shape)
        for i in range(n):
            ref = build_attitude_command(u[i], dem[i], cur[i], models[i], maps[i], limits[i])
            got = np.array([*q[i], thrust[i], roll[i], pitch[i], yaw[i]])
            want = np.array([*ref.q, ref.thrust, ref.roll, ref.pitch, ref.yaw_ned])
            worst = max(worst, float(np.abs(got - want).max()))
            assert abs(roll[i]) <= limits[i].max_tilt and abs(pitch[i]) <= limits[i].max_tilt
            assert limits[i].thrust_min <= thrust[i] <= limits[i].thrust_max
        assert np.all(np.isfinite(q)) and np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert worst <= 1e-12, worst
    with pytest.raises(ValueError):
        build_attitude_commands(np.zeros((n - 1, 4)), np.zeros(n - 1), np.zeros(n - 1), shape)


class _Mav:
    """A pymavlink encoder with a chosen sequence number and source."""

    @staticmethod
    def make(seq: int, sysid: int, compid: int) -> pm.MAVLink:
        mav = pm.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        mav.seq = seq
        return mav


def test_attitude_target_packet_is_pymavliks_bytes():
    rng = np.random.default_rng(3)
    for k in range(300):
        q = rng.normal(size=4)
        q = tuple((q / np.linalg.norm(q)).tolist())
        rates = (0.0, 0.0, 0.0) if k % 2 else tuple(rng.normal(size=3).tolist())
        thrust = float(rng.uniform(0, 1)) if k % 7 else 0.0
        ms = int(rng.integers(0, 2**32))
        sysid, compid, mask, seq = int(rng.integers(1, 256)), int(rng.integers(0, 256)), 7 if k % 3 else 0, k % 256
        if k % 11 == 0:  # an all-zero tail: truncated to one byte
            q, rates, thrust, compid, mask, ms = (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0, 0, 0
        ours = AttitudeTargetPacket(ms, sysid, compid, mask, q, rates, thrust).pack(_Mav.make(seq, 255, 190))
        theirs = pm.MAVLink_set_attitude_target_message(ms, sysid, compid, mask, list(q), *rates, thrust)
        assert ours == bytes(theirs.pack(_Mav.make(seq, 255, 190)))
        m = pm.MAVLink(None).decode(bytearray(ours))
        assert m.get_type() == "SET_ATTITUDE_TARGET" and m.target_system == sysid and m.get_seq() == seq


def test_team_packets_packed_together_are_pymavlinks_bytes():
    """The payloads attitude_target_packets packs for the team in one array are the
    bytes pymavlink packs for each message (float32 rounding, zero tails)."""
    rng = np.random.default_rng(8)
    n = 40
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    q[3] = (1.0, 0.0, 0.0, 0.0)
    thrust = rng.uniform(0, 1, n)
    thrust[3], thrust[5] = 0.0, 1.0
    sysids = [int(s) for s in rng.integers(1, 256, n)]
    for ms in (0, 123456789, 2**32 - 1):
        for k, pk in enumerate(attitude_target_packets(sysids, q, thrust, ms)):
            assert pk.payload is not None and len(pk.payload) == 39
            theirs = pm.MAVLink_set_attitude_target_message(ms, sysids[k], 1, 7, q[k].tolist(), 0, 0, 0, thrust[k])
            seq = (k * 7) % 256
            assert pk.pack(_Mav.make(seq, 255, 190)) == bytes(theirs.pack(_Mav.make(seq, 255, 190))), k


def test_a_signing_link_signs_the_fast_packet():
    mav = _Mav.make(9, 255, 190)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 123456
    buf = AttitudeTargetPacket(1000, 3, 1, 7, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5).pack(mav)
    assert buf[2] & 0x01 and len(buf) == 10 + buf[1] + 2 + 13  # signed: incompat flag and signature


def test_team_packets_checked_together():
    q = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    pks = attitude_target_packets([1, 2, 3], q, np.array([0.1, 0.5, 1.0]), 2**32 + 5)
    assert [p.target_system for p in pks] == [1, 2, 3] and all(p.time_boot_ms == 5 for p in pks)
    assert all(p.type_mask == 7 and p.target_component == 1 for p in pks)
    for bad_q, bad_t, what in (
        ([1.0, 0.1, 0.0, 0.0], 0.5, "norm"),
        ([np.nan, 0.0, 0.0, 0.0], 0.5, "finite"),
        ([1.0, 0.0, 0.0, 0.0], 1.2, "thrust"),
        ([1.0, 0.0, 0.0, 0.0], np.nan, "thrust"),
    ):
        qq, tt = q.copy(), np.array([0.1, 0.5, 1.0])
        qq[1], tt[1] = bad_q, bad_t
        with pytest.raises(ValueError, match=f"vehicle 2: .*{what}"):
            attitude_target_packets([1, 2, 3], qq, tt, 0)
    with pytest.raises(ValueError, match="sysid"):
        attitude_target_packets([1, 0, 3], q, np.array([0.1, 0.5, 1.0]), 0)


def _reference_records(mav: pm.MAVLink, name: str, tick: int, x, x_law, u, flags, lead) -> list[bytes]:
    """The records as pymavlink encodes them (the encoder before issue 14)."""
    data = np.zeros((x.shape[0], 58), dtype=np.float32)
    data[:, 0], data[:, 1] = flags, lead
    data[:, 2:22] = tick_records._pairs(x)
    if lead:
        data[:, 30:50] = tick_records._pairs(x_law)
    data[:, 22:30] = tick_records._pairs(np.nan_to_num(u))
    out = []
    for i in range(x.shape[0]):
        out.append(mav.debug_float_array_encode(tick, name.encode(), i + 1, data[i].tolist()).pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


@pytest.mark.parametrize("lead", [0, 3])
def test_tick_records_are_pymavlinks_bytes(lead: int):
    rng = np.random.default_rng(lead)
    n = 20
    for k, seq in enumerate((0, 250, 17)):
        x, x_law, u = rng.normal(size=(n, 10)), rng.normal(size=(n, 10)), rng.normal(size=(n, 4))
        u[2, 1] = np.nan
        flags = [int(f) for f in rng.integers(0, 8, n)]
        name = tick_records.TICK_NAME if k else tick_records.START_NAME
        a, b = _Mav.make(seq, 255, tick_records.TICK_COMPONENT), _Mav.make(seq, 255, tick_records.TICK_COMPONENT)
        ours = tick_records.encode(a, name, 1000 + k, x, x_law, u, flags, lead)
        assert ours == _reference_records(b, name, 1000 + k, x, x_law, u, flags, lead)
        assert a.seq == b.seq == (seq + n) % 256
    # and they decode back (the replay's reader) to the float64 values
    mav = pm.MAVLink(None)
    msgs = [mav.decode(bytearray(p)) for p in ours]
    recs = tick_records.decode(
        np.arange(n),
        np.array([m.time_usec for m in msgs]),
        np.array([m.name.encode() for m in msgs], dtype="S10"),
        np.array([m.array_id for m in msgs]),
        np.array([m.data for m in msgs], dtype=np.float32),
    )
    assert np.abs(recs.x - x).max() < 1e-12 and recs.flags.tolist() == flags


def test_send_inputs_on_real_links_equals_the_per_vehicle_path():
    """Three vehicles on real links to one UDP peer: the team pass sends, in order, the
    commands the per-vehicle builder makes (q, thrust to float32), integrates the
    heading demands, records what was sent; a bad one raises with nothing queued."""
    m = load_mission(ROOT / "missions" / "waypoints.yaml")
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    port = peer.getsockname()[1]
    specs, models, limits, maps = m.vehicles(), m.vehicle_models(), m.protection_limits(), m.thrust_maps()
    vs = [
        FleetVehicle(
            i,
            specs[i],
            Link(f"udpout:127.0.0.1:{port}"),
            VehicleTelemetry(specs[i].system_id),
            models[i],
            limits[i],
            maps[i],
        )
        for i in range(3)
    ]
    try:
        rng = np.random.default_rng(5)
        h = 0.02
        yaw0 = [0.3, -2.0, 3.1]
        for v, y in zip(vs, yaw0, strict=True):
            v.yaw_demand = y
        dec = pm.MAVLink(None)
        for k in range(5):
            u = rng.normal(size=(3, 4)) * [0.3, 0.3, 5.0, 4.0]
            cur = rng.uniform(-3, 3, 3)
            want_dem = [
                v.yaw_demand + max(-v.limits.max_yaw_rate, min(v.limits.max_yaw_rate, u[i, 3])) * h
                for i, v in enumerate(vs)
            ]
            refs = [
                build_attitude_command(u[i], want_dem[i], cur[i], v.model, v.thrust_map, v.limits)
                for i, v in enumerate(vs)
            ]
            with SendBatch() as batch:
                cmds = send_inputs(vs, u, h, cur, batch)
                assert len(batch) == 3
            for i, (v, c, r) in enumerate(zip(vs, cmds, refs, strict=True)):
                assert v.yaw_demand == want_dem[i] and v.last_command is c and v.commands_sent == k + 1
                assert (
                    np.abs(np.array([*c.q, c.thrust, c.roll, c.pitch]) - [*r.q, r.thrust, r.roll, r.pitch]).max()
                    <= 1e-12
                )
                got = dec.decode(bytearray(peer.recv(300)))
                assert got.get_type() == "SET_ATTITUDE_TARGET" and got.target_system == v.sysid
                assert got.type_mask == 7 and got.q == [float(np.float32(a)) for a in c.q]
                assert got.thrust == float(np.float32(c.thrust))
                assert np.array_equal(v.sent[-1][1], u[i])
        bad = np.zeros((3, 4))
        bad[2, 2] = np.nan  # NaN thrust deviation: hover, still sent
        before = [v.commands_sent for v in vs]
        send_inputs(vs, bad, h, [0.0, 0.0, 0.0])
        assert [v.commands_sent for v in vs] == [b + 1 for b in before]
        for _ in range(3):
            assert dec.decode(bytearray(peer.recv(300))).get_type() == "SET_ATTITUDE_TARGET"
        with SendBatch() as batch:  # a builder gone wrong (thrust beyond the map): nothing queued
            vs[1].thrust_map = ThrustMap(hover=math.nan)
            with pytest.raises(ValueError, match=f"vehicle {vs[1].sysid}"):
                send_inputs(vs, np.zeros((3, 4)), h, [0.0, 0.0, 0.0], batch)
            assert len(batch) == 0
    finally:
        peer.close()
        for v in vs:
            v.link.close()


def _advance_before(v: FleetVehicle, x: np.ndarray, t_from: float, t_to: float, uplink_s: float) -> np.ndarray:
    """FleetVehicle.advance as it was before issue 14 (every remembered command's time computed)."""
    grid = 0.0005
    n_total = int(round((t_to - t_from) / grid))
    if n_total <= 0:
        return x
    sent, u, pos = v.sent, np.zeros(4), 0
    times = [(t + uplink_s - t_from) / grid for t, _ in sent]
    i = 0
    while i < len(sent) and times[i] <= 0:
        u = sent[i][1]
        i += 1
    if i == 0 and sent:
        u = sent[0][1]
    for j in range(i, len(sent)):
        step = min(int(round(times[j])), n_total)
        if step > pos:
            x = v._phi_gamma(step - pos, x, u)
            pos = step
        u = sent[j][1]
        if pos >= n_total:
            break
    if pos < n_total:
        x = v._phi_gamma(n_total - pos, x, u)
    return x + v.drift(n_total * grid)


def test_advance_scans_from_the_newest_command_with_the_same_result():
    m = load_mission(ROOT / "missions" / "waypoints.yaml")
    v = FleetVehicle(
        0,
        m.vehicles()[0],
        Link("udpin:127.0.0.1:0"),
        VehicleTelemetry(1),
        m.vehicle_models()[0],
        m.protection_limits()[0],
        m.thrust_maps()[0],
    )
    try:
        rng = np.random.default_rng(11)
        for rep in range(300):
            v.sent.clear()
            n = int(rng.integers(0, 70))
            t = np.cumsum(rng.uniform(0.0, 0.04, n)) if n else np.zeros(0)
            for tj in t:
                v.sent.append((float(tj), rng.normal(size=4) * 0.1))
            v.disturbance = rng.normal(size=3) * 0.1 if rep % 2 else np.zeros(3)
            end = float(t[-1]) if n else 0.0
            t_from = end - float(rng.uniform(-0.1, 1.5))
            t_to = t_from + float(rng.uniform(-0.01, 0.6))
            x = rng.normal(size=10)
            up = float(rng.uniform(0, 0.2))
            assert np.array_equal(v.advance(x, t_from, t_to, up), _advance_before(v, x, t_from, t_to, up)), rep
    finally:
        v.link.close()


def test_team_advance_equals_each_vehicles_advance():
    """advance_team (the command tick's measurement, one stacked product per piece)
    gives each vehicle's FleetVehicle.advance bit for bit: different command histories
    (none, one, dozens with jittered times), uplink delays, advances (none, negative, up
    to 0.6 s), a disturbance on some; and a second model has its own ZOH table."""
    m = load_mission(ROOT / "missions" / "waypoints.yaml")
    spec, limits, tmap = m.vehicles()[0], m.protection_limits()[0], m.thrust_maps()[0]
    models = [m.vehicle_models()[0], VehicleModel(mass=2.3)]
    n = 24
    vs = [
        FleetVehicle(i, spec, Link("udpin:127.0.0.1:0"), VehicleTelemetry(1), models[i % 5 == 4], limits, tmap)
        for i in range(n)
    ]
    try:
        rng = np.random.default_rng(21)
        for rep in range(20):
            for v in vs:
                v.sent.clear()
                k = int(rng.integers(0, 3)) if v.index % 4 == 0 else int(rng.integers(20, 70))
                for j in range(k):
                    v.sent.append((0.02 * j + float(rng.uniform(0, 0.004)), rng.normal(size=4) * 0.1))
                v.disturbance = rng.normal(size=3) * 0.1 if v.index % 3 == rep % 3 else np.zeros(3)
            t_to = 1.4
            t_from = [t_to - float(rng.uniform(-0.01, 0.6)) for _ in vs]
            t_from[1] = t_to  # no advance
            up = [float(rng.uniform(0, 0.15)) for _ in vs]
            x = rng.normal(size=(n, 10))
            got = advance_team(vs, x, t_from, t_to, up)
            want = np.stack([v.advance(x[i], t_from[i], t_to, uplink_s=up[i]) for i, v in enumerate(vs)])
            assert np.array_equal(got, want), rep
            assert np.array_equal(got[1], x[1])
        assert advance_team([], np.zeros((0, 10)), [], 1.0, []).shape == (0, 10)
    finally:
        for v in vs:
            v.link.close()
