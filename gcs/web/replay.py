"""The web view of a logged flight (``gcs replay LOG --web``): the rebuilt command
ticks (:mod:`gcs.replay.states`) turned into the live view's frames
(:func:`gcs.web.state.build_frame`) at :data:`RATE_HZ`, sent to the page at once; the
page plays them (play/pause, speed, time slider).

Per vehicle and frame, from the log: mode and armed from the latest HEARTBEAT,
battery from SYS_STATUS, the last STATUSTEXT, and the message rate (records from its
autopilot in the last second). Loss is not rebuilt (``-``). Events are the report's
(:mod:`gcs.replay.report`: the station's from summary.json, STATUSTEXT warnings,
telemetry silences), each shown from its time on.
"""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np

from ..mavlink.profiles import profile_for
from ..replay.report import Replay, _events
from ..replay.states import vehicle_refs
from .live import path_points
from .server import WebServer
from .state import FrameInput, VehicleStatus, build_frame, build_layout, running_figures

RATE_HZ = 10.0
"""Frames per second of mission time."""


def _latest(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index of the latest record at or before each ``at`` (-1: none); ``times`` sorted."""
    return np.searchsorted(times, at, side="right") - 1


def replay_frames(rp: Replay, rate_hz: float = RATE_HZ) -> list[dict[str, Any]]:
    """The flight's frames every 1/``rate_hz`` s of mission time (and its last tick)."""
    m = rp.mission
    team = m.team()
    fl = rp.flown()
    if fl.ticks.size == 0:
        return []
    h = fl.h
    t = fl.ticks * h
    xd_all = rp.ref[np.minimum(fl.ticks, rp.ref.shape[0] - 1)]
    tatd, fdev = running_figures(fl.x, xd_all, t, m.spec.controller.tatd_start_s, team)
    step = max(1, int(round(1.0 / (rate_hz * h))))
    sel = np.unique(np.r_[np.arange(0, t.size, step), t.size - 1])
    wall = fl.t0_unix + t[sel]
    log = rp.log
    first = float(log.records.time.min()) if log.records.time.size else fl.t0_unix
    refs = vehicle_refs(m)
    profiles = {v.get("drone"): v.get("profile") for v in (rp.summary or {}).get("vehicles", [])}
    hb, ss, st = log.series("HEARTBEAT"), log.series("SYS_STATUS"), log.series("STATUSTEXT")
    rec = log.records
    per: list[dict[str, Any]] = []
    for v in refs:
        d: dict[str, Any] = {}
        s = hb.source(v.sysid, v.compid)
        o = np.argsort(s.time, kind="stable")
        d["hb"], d["hb_t"] = s.fields[o], s.time[o]
        s = ss.source(v.sysid, v.compid)
        o = np.argsort(s.time, kind="stable")
        d["ss"], d["ss_t"] = s.fields[o], s.time[o]
        s = st.source(v.sysid)
        o = np.argsort(s.time, kind="stable")
        d["st"], d["st_t"] = s.fields[o], s.time[o]
        d["rx_t"] = np.sort(rec.time[(rec.sysid == v.sysid) & (rec.compid == v.compid)])
        auto = int(d["hb"]["autopilot"][0]) if len(d["hb"]) else None
        try:
            d["profile"] = profile_for(auto, profiles.get(v.drone + 1))
        except Exception:  # noqa: BLE001 - an autopilot we have no profile for: modes as numbers
            d["profile"] = None
        d["i_hb"], d["i_ss"], d["i_st"] = _latest(d["hb_t"], wall), _latest(d["ss_t"], wall), _latest(d["st_t"], wall)
        d["rate"] = (
            np.searchsorted(d["rx_t"], wall, side="right") - np.searchsorted(d["rx_t"], wall - 1.0, side="right")
        ).astype(float)
        per.append(d)
    events = _events(rp, [])
    ev_t = np.array([e["t_s"] if e.get("t_s") is not None else -np.inf for e in events])
    names = [f"drone {v.drone + 1} (sysid {v.sysid})" for v in refs]
    frames = []
    for j, k in enumerate(sel):
        status = []
        for i, d in enumerate(per):
            mode, armed, batt, volt, text = "?", False, None, None, None
            a = d["i_hb"][j]
            if a >= 0:
                f = d["hb"][a]
                armed = bool(int(f["base_mode"]) & 128)
                hbv = SimpleNamespace(base_mode=int(f["base_mode"]), custom_mode=int(f["custom_mode"]))
                mode = d["profile"].mode_name(hbv) if d["profile"] is not None else str(int(f["custom_mode"]))
            b = d["i_ss"][j]
            if b >= 0:
                f = d["ss"][b]
                batt = float(f["battery_remaining"]) if int(f["battery_remaining"]) >= 0 else None
                volt = float(f["voltage_battery"]) * 1e-3 if int(f["voltage_battery"]) != 65535 else None
            c = d["i_st"][j]
            if c >= 0:
                text = bytes(d["st"][c]["text"]).split(b"\0")[0].decode("utf-8", "replace")
            status.append(
                VehicleStatus(names[i], mode, armed, float(d["rate"][j]), None, bool(fl.held[k, i]), batt, volt, text)
            )
        shown = [dict(e, flight_s=None) for e, te in zip(events, ev_t, strict=True) if te <= t[k] + 1e-9]
        inp = FrameInput(
            "mission",
            float(wall[j] - first),
            float(t[k]),
            fl.x[k],
            xd_all[k],
            status,
            None if np.isnan(tatd[k]) else float(tatd[k]),
            None if np.isnan(fdev[k]) else float(fdev[k]),
            shown,
        )
        frames.append(build_frame(inp, team))
    return frames


def replay_hello(rp: Replay, frames: list[dict[str, Any]]) -> dict[str, Any]:
    """The replay's hello: the layout, no commands, every frame."""
    m = rp.mission
    pts = path_points(m)
    names = [f"drone {v.drone + 1} (sysid {v.sysid})" for v in vehicle_refs(m)]
    msg = build_layout(
        m.team(),
        pts,
        names,
        duration_s=float(rp.ref_t[-1]),
        tatd_start_s=m.spec.controller.tatd_start_s,
        mode="replay",
        commands=False,
        mission_name=m.spec.name,
    )
    msg["frames"] = frames
    return msg


async def serve_replay(rp: Replay, host: str, port: int, echo: Callable[[str], None]) -> None:
    """Serve the replay's page until SIGINT or SIGTERM."""
    frames = replay_frames(rp)
    hello = replay_hello(rp, frames)
    server = WebServer(host, port, lambda: hello)
    url = await server.start()
    echo(
        f"gcs: replay web view: {url} ({len(frames)} frames, {frames[-1]['mission_s'] if frames else 0:.1f} s "
        "of mission); Ctrl-C to stop"
    )
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):
            pass
    try:
        await stop.wait()
    finally:
        await server.stop()
