"""A MAVLink peer for link tests: a real pymavlink ``mavutil.mavlink_connection`` in a
thread, speaking real UDP/TCP on 127.0.0.1 to the station's :class:`gcs.mavlink.link.Link`.

It plays a vehicle (or a stranger): sends what the test tells it to, records what it
receives, answers COMMAND_LONG with scripted COMMAND_ACKs and serves parameters
(PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE) from a dictionary.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

from gcs.mavlink.link import mavlink, mavutil

AckScript = Callable[[object], list[tuple[float, int, int]]]
"""COMMAND_LONG -> [(delay s, MAV_RESULT, progress), ...] replies (empty: never answer)."""


def ack_accept(_: object) -> list[tuple[float, int, int]]:
    """Answer every command ACCEPTED at once."""
    return [(0.0, mavlink.MAV_RESULT_ACCEPTED, 0)]


def free_udp_port() -> int:
    """A port nobody on 127.0.0.1 uses right now (bind port 0, read, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Peer:
    """A vehicle simulated with pymavlink in a background thread."""

    def __init__(
        self,
        url: str,
        sysid: int,
        compid: int = 1,
        *,
        acks: AckScript = ack_accept,
        params: dict[str, tuple[float, int]] | None = None,
        param_set_allowed: bool = True,
        autopilot: int = mavlink.MAV_AUTOPILOT_PX4,
    ) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
        if isinstance(getattr(self.conn, "port", None), socket.socket) and url.startswith("udp"):
            # bursts of hundreds of datagrams overflow the default buffer (docs/method.md §10)
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sysid = sysid
        self.compid = compid
        self.autopilot = autopilot
        self.acks = acks
        self.params = dict(params or {})
        """name -> (value, MAV_PARAM_TYPE), values as ArduPilot would cast them."""
        self.param_set_allowed = param_set_allowed
        self.received: list[tuple[float, object]] = []
        """(monotonic receive time, message) of everything received."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"peer {sysid}")
        self._thread.start()

    # -- sending ------------------------------------------------------------------
    @property
    def mav(self):
        return self.conn.mav

    def send(self, msg) -> None:
        with self._lock:
            self.conn.mav.send(msg)

    def heartbeat(self, custom_mode: int = 0, base_mode: int = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) -> None:
        self.send(
            self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, self.autopilot, base_mode, custom_mode, mavlink.MAV_STATE_STANDBY
            )
        )

    def attitude(self, roll: float, pitch: float = 0.0, yaw: float = 0.0, t_ms: int = 0) -> None:
        self.send(self.mav.attitude_encode(t_ms, roll, pitch, yaw, 0.0, 0.0, 0.0))

    def raw(self, data: bytes) -> None:
        """Write bytes straight to the socket (garbage tests)."""
        with self._lock:
            self.conn.write(data)

    # -- receiving ----------------------------------------------------------------
    def of_type(self, mtype: str) -> list[object]:
        with self._lock:
            return [m for _, m in self.received if m.get_type() == mtype]

    def times_of(self, mtype: str) -> list[float]:
        with self._lock:
            return [t for t, m in self.received if m.get_type() == mtype]

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.02)
            except OSError:
                if self._stop.is_set():
                    return
                continue
            if m is None or m.get_type() == "BAD_DATA":
                continue
            with self._lock:
                self.received.append((time.monotonic(), m))
            t = m.get_type()
            if t == "COMMAND_LONG" and m.target_system == self.sysid:
                self._answer_command(m)
            elif t == "PARAM_REQUEST_READ" and m.target_system == self.sysid:
                self._param_value(m.param_id)
            elif t == "PARAM_SET" and m.target_system == self.sysid:
                if self.param_set_allowed and m.param_id in self.params:
                    self.params[m.param_id] = (m.param_value, m.param_type)
                self._param_value(m.param_id)

    def _answer_command(self, m) -> None:
        src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
        for delay, result, progress in self.acks(m):
            ack = self.mav.command_ack_encode(m.command, result, progress, 0, src_sys, src_comp)
            if delay <= 0:
                self.send(ack)
            else:
                threading.Timer(delay, self.send, (ack,)).start()

    def _param_value(self, name: str) -> None:
        if name not in self.params:
            return
        names = sorted(self.params)
        value, ptype = self.params[name]
        self.send(self.mav.param_value_encode(name.encode(), value, ptype, len(names), names.index(name)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()

    def __enter__(self) -> Peer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
