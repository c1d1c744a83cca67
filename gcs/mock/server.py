"""The mock vehicle as a MAVLink 2 endpoint on UDP: one thread, one socket, real time.

Transport (``MockConfig.connection``):

* ``udpout:HOST:PORT`` (default, as PX4 SITL): the mock sends to a ground station that
  listens there (pymavlink ``udpin:HOST:PORT``, MAVSDK ``udpin://HOST:PORT``) and
  answers on the socket it sends from.
* ``udpin:HOST:PORT`` (``udp:`` is an alias): the mock listens; it starts sending once
  a ground station has written to it (pymavlink ``udpout:HOST:PORT``) and answers every
  peer heard from in the last 10 s.

Datagrams: with ``MockConfig.datagram_bytes`` > 0 (e.g. 1400; default 0, one packet per
datagram) the packets due at the same instant (one loop pass: a tick's streams, a
command's ACK with them) go out joined in datagrams of at most that many bytes, as a real
autopilot's UDP port sends its buffer once per loop (PX4's mavlink module, ArduPilot's UDP
driver); loss, jitter, duplicates and corruption act on each packet first, and a corrupted
packet goes alone.

MAVLink: pymavlink's MAVLink 2 codec for the ``common`` dialect, used directly (not
through ``mavutil``, whose dialect is process-global, so that mocks can also run as
threads inside the station's process). sysid from the config, component 1.

FILE_TRANSFER_PROTOCOL (MAVLink FTP): answered as an empty read-only file system
(:mod:`gcs.mock.ftp`), so a ground station's file requests fail at once.

TIMESYNC: a request (``tc1 = 0``) is answered like PX4 does, ``tc1`` = time since boot
in ns (the clock of every ``time_boot_ms``; it restarts at a reboot), ``ts1`` echoed.
The answer is stamped when the request is handled, i.e. after the inbound
``latency_ms``, and leaves through the outbound path with its latency, loss and
faults (jitter, bursts, freeze, ...), like the telemetry it is meant to time.
"""

from __future__ import annotations

import collections
import heapq
import itertools
import logging
import math
import select
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from . import ftp
from .config import MockConfig
from .faults import FaultInjector, FaultSpec, VehicleCrash
from .missions import MISSION_MESSAGES, mission_answer
from .modes import Behaviour
from .params import ParamStore, Settings, table_for
from .telemetry import AUTOPILOT_VERSION, REQUESTABLE, Telemetry
from .vehicle import ACCEPTED, DENIED, UNSUPPORTED, MockAutopilot

log = logging.getLogger("gcs.mock")

PEER_TIMEOUT_S = 10.0
"""udpin mode: peers silent for longer than this are no longer sent to."""
MAX_PEERS = 8
"""udpin mode: most ground stations answered at once (the least recently heard is dropped)."""
ORPHAN_LAND_AFTER_S = 5.0
"""Orphaned (:meth:`MockVehicle.exit_when_landed`) with the data-link-loss failsafe off
(``gcs_loss_timeout_s`` 0): land after this long anyway, s."""
ORPHAN_DISARM_S = 2.0
"""Orphaned, armed and idle on the ground this long: disarm (PX4's COM_DISARM_LAND), s."""
ORPHAN_MAX_S = 180.0
"""Orphaned: exit after this long even if not landed (a vehicle that cannot land), s."""
MAX_MESSAGE_ID = 0xFFFFFF
"""Largest MAVLink 2 message id (24 bits)."""
WAKE_S = 0.1
"""Longest sleep of the loop with nothing due, s (how soon an orphaned vehicle is checked)."""
RCVBUF_BYTES = 1 << 20
"""SO_RCVBUF asked for (the default holds only ~256 small datagrams, docs/method.md §10)."""

CMD_NAV_LAND = mavlink.MAV_CMD_NAV_LAND
CMD_NAV_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
CMD_NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
CMD_DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CMD_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
CMD_GET_MESSAGE_INTERVAL = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
CMD_REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE
CMD_REQUEST_AUTOPILOT_CAPABILITIES = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES

RELATIVE_FRAMES = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
AMSL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT}


@dataclass(frozen=True)
class Endpoint:
    """A parsed ``udpin:`` / ``udpout:`` connection string."""

    listen: bool
    """True for udpin (bind and answer), False for udpout (send to the address)."""
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> Endpoint:
        """Parse ``udpin:HOST:PORT``, ``udp:HOST:PORT`` or ``udpout:HOST:PORT``."""
        scheme, _, rest = url.partition(":")
        host, _, port_s = rest.rpartition(":")
        if scheme not in ("udpin", "udp", "udpout") or not host or not port_s.isdigit():
            raise ValueError(f"mock connection must be udpin:HOST:PORT or udpout:HOST:PORT, got {url!r}")
        port = int(port_s)
        if not 0 <= port <= 65535 or (scheme == "udpout" and port == 0):
            raise ValueError(f"bad UDP port in {url!r}")
        return cls(listen=scheme != "udpout", host=host.strip("/"), port=port)

    def __str__(self) -> str:
        return f"{'udpin' if self.listen else 'udpout'}:{self.host}:{self.port}"


_PARAM_MESSAGES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})


def _param_name(param_id: str | bytes) -> str:
    """A PARAM_* message's param_id as text (pymavlink gives str, NUL-trimmed, or bytes)."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]


def _message_id(value: float) -> int:
    """A message id from a command parameter: -1 unless a finite whole number 0..2^24-1."""
    if not math.isfinite(value) or value != int(value) or not 0 <= value <= MAX_MESSAGE_ID:
        return -1
    return int(value)


class _Outbox:
    """The MAVLink encoder's file: collects encoded packets for the send path."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.packets.append(bytes(buf))


class MockVehicle:
    """One mock vehicle serving MAVLink on UDP in real time.

    Use :meth:`start` / :meth:`stop` to run it in a background thread, or :meth:`serve`
    to run it in the calling thread until a stop event is set. Settings in
    :class:`gcs.mock.config.MockConfig`.
    """

    def __init__(self, config: MockConfig) -> None:
        self.cfg = config
        self.endpoint = Endpoint.parse(config.connection)
        self.rng = np.random.default_rng(config.seed)
        self._outbox = _Outbox()
        self.mav = mavlink.MAVLink(self._outbox, srcSystem=config.sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._handler_errors: set[str] = set()
        self.handler_errors = 0
        """Received messages whose handling raised (answered FAILED when a command; logged once per type)."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        except OSError:
            pass
        if self.endpoint.listen:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((self.endpoint.host, self.endpoint.port))
        else:
            self.sock.bind(("", 0))
        self.sock.setblocking(False)
        self.peers: dict[tuple[str, int], float] = {}
        """udpin mode: address -> last time heard (s, monotonic)."""
        self.gcs_seen: set[tuple[int, int]] = set()
        """(sysid, compid) of every peer that sent a HEARTBEAT."""
        now = time.monotonic()
        self.params = ParamStore(table_for(config.autopilot), Settings.from_config(config), config.params_file)
        """The parameters (PARAM_* protocol) and the settings they drive."""
        self.autopilot = MockAutopilot(config, now, self.rng, self.params.settings)
        self.autopilot.arm_failures = self.params.arm_failures()
        """The flight logic and physics."""
        self.telemetry = Telemetry(self.autopilot, self.mav, config, self.rng, now)
        """The message builder and stream schedule."""
        self.stream_epoch: float | None = None
        """The telemetry's stream grid (:attr:`Telemetry.epoch`; None: none), see :meth:`align_streams`."""
        self._inbox: collections.deque[tuple[float, mavlink.MAVLink_message]] = collections.deque()
        self._sendq: list[tuple[float, int, bytes, bool]] = []
        """Packets to send: a heap of (due time, sequence, bytes, alone) -- jitter reorders
        them; ``alone``: sent in a datagram of its own (a corrupted packet)."""
        self._seq = itertools.count()
        self._latency = config.latency_ms / 1000.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.ready = threading.Event()
        """Set once the socket is bound and the loop is running."""
        self._orphaned_at: float | None = None
        self.packets_dropped = 0
        """Outgoing telemetry packets dropped by the ``loss`` knob."""
        spec = FaultSpec.parse(config.faults)
        self.faults: FaultInjector | None = FaultInjector(spec, self.rng) if spec.any else None
        """The fault injector (None: no faults)."""
        self.signing = None
        """The incoming-signature guard (None: no signing), see :mod:`gcs.mavlink.signing`."""
        if config.signing_key_file:
            from ..mavlink.signing import SigningGuard, configure, load_key

            key = load_key(config.signing_key_file)
            configure(self.mav, key, sign_outgoing=True, link_id=0)
            self.signing = configure(
                self._parser, key, sign_outgoing=False, guard=SigningGuard(require=config.require_signing)
            )
            del key

    def _new_parser(self) -> mavlink.MAVLink:
        """A fresh receive codec (after pymavlink raised on garbage), signing as before."""
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        if self.signing is not None:
            from ..mavlink.signing import configure

            old = self._parser.signing
            configure(parser, old.secret_key, sign_outgoing=False, guard=self.signing, timestamp=old.timestamp)
            parser.signing.stream_timestamps = self._parser.signing.stream_timestamps
            parser.signing.badsig_count = old.badsig_count  # the guard tells bad signatures by this count
        return parser

    @property
    def local_address(self) -> tuple[str, int]:
        """The (host, port) the mock's socket is bound to."""
        host, port = self.sock.getsockname()[:2]
        return host, port

    @property
    def running(self) -> bool:
        """True while the background thread started by :meth:`start` is alive."""
        return self._thread is not None and self._thread.is_alive()

    # --- lifecycle -----------------------------------------------------------------------

    def start(self) -> MockVehicle:
        """Run :meth:`serve` in a daemon thread; returns once it is running."""
        if self._thread is not None:
            raise RuntimeError("mock vehicle already started")
        self._thread = threading.Thread(target=self.serve, name=f"mock-{self.cfg.sysid}", daemon=True)
        self._thread.start()
        self.ready.wait(5.0)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the loop (thread or :meth:`serve`) and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def exit_when_landed(self) -> None:
        """The ground station that started this mock is gone: keep flying the vehicle's own
        failsafes (offboard loss: hold; no ground-station HEARTBEAT: land, as PX4's
        data-link-loss action) and end :meth:`serve` once disarmed on the ground.
        Idempotent; thread-safe (read by the serving loop)."""
        if self._orphaned_at is None:
            self._orphaned_at = time.monotonic()

    def _orphan_done(self, now: float) -> bool:
        """Orphaned: whether to end now (landed, or :data:`ORPHAN_MAX_S` passed); lands the
        vehicle itself when its data-link-loss failsafe is off."""
        t0 = self._orphaned_at
        if t0 is None:
            return False
        ap = self.autopilot
        if not ap.armed:
            log.info("sysid %d: orphaned and disarmed on the ground: exiting", self.cfg.sysid)
            return True
        if now - t0 > ORPHAN_MAX_S:
            log.warning("sysid %d: orphaned %.0f s and still armed: exiting", self.cfg.sysid, now - t0)
            return True
        if ap.plant.on_ground and ap.behaviour == Behaviour.HOLD and now - t0 > ORPHAN_DISARM_S:
            ap._disarm("auto-disarm: on the ground, no ground station")
            return False
        if not ap._gcs_loss_on() and now - t0 > ORPHAN_LAND_AFTER_S and ap.behaviour not in (Behaviour.LAND,):
            log.warning("sysid %d: orphaned, no data-link-loss failsafe: landing", self.cfg.sysid)
            ap.land(now)
        return False

    def __enter__(self) -> MockVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def serve(self, stop: threading.Event | None = None) -> None:
        """Run in the calling thread until :meth:`stop` is called or ``stop`` is set.

        The loop is :meth:`begin`, then :meth:`step` at every wake-up (the socket readable,
        or :meth:`next_deadline` reached), then :meth:`close`; :mod:`gcs.mock.group` runs
        the same steps for many vehicles in one loop."""
        stop_ev = stop if stop is not None else self._stop
        self.begin()
        try:
            while not (stop_ev.is_set() or self._stop.is_set()):
                now = time.monotonic()
                wait = max(0.0, self.next_deadline(now) - now)
                readable, _, _ = select.select([self.sock], [], [], wait)
                if self.step(bool(readable)):
                    break
        finally:
            self.close()

    def align_streams(self, epoch: float | None) -> None:
        """Put the telemetry streams on the grid ``epoch + k * interval`` (s, monotonic;
        None: off), as :mod:`gcs.mock.group` does for all the vehicles of one loop, so one
        wake-up serves them all; also after a reboot."""
        self.stream_epoch = epoch
        self.telemetry.epoch = epoch

    def begin(self) -> None:
        """Log the vehicle as ready and set :attr:`ready` (the socket is bound already)."""
        log.info(
            "sysid %d: mock %s ready on %s (local %s:%d), home ENU %s, yaw_enu %.3f rad",
            self.cfg.sysid,
            self.cfg.autopilot,
            self.endpoint,
            *self.local_address,
            list(self.cfg.home),
            self.cfg.yaw_enu,
        )
        self.ready.set()

    def next_deadline(self, now: float) -> float:
        """When (s, monotonic) :meth:`step` must run next if nothing arrives: the earliest
        of the autopilot's timers, the telemetry streams, the inbox (inbound latency), the
        send queue, and ``now`` + :data:`WAKE_S` (the orphan checks)."""
        deadline = min(self.autopilot.next_deadline(), self.telemetry.next_deadline(), WAKE_S + now)
        if self._inbox:
            deadline = min(deadline, self._inbox[0][0])
        if self._sendq:
            deadline = min(deadline, self._sendq[0][0])
        return deadline

    def step(self, readable: bool) -> bool:
        """One pass of the loop, at the current time: read the socket (``readable``), act
        on the messages due, advance the physics, send what is due. Returns True when the
        vehicle is done (orphaned and landed, :meth:`exit_when_landed`)."""
        if readable:
            self._receive(time.monotonic())
        now = time.monotonic()
        while self._inbox and self._inbox[0][0] <= now:
            self._handle(self._inbox.popleft()[1], now)
        # event-driven physics: the state at the message times (sub-steps inside)
        self.autopilot.advance(now)  # (a reboot replaces the autopilot)
        if self.faults is not None:
            self._vehicle_faults(now)
        self._send_telemetry(now)
        self._flush(now)
        return self._orphan_done(now)

    def close(self) -> None:
        """Close the socket (the end of :meth:`serve`; idempotent)."""
        if self.sock.fileno() >= 0:
            self.sock.close()
            log.info("sysid %d: mock stopped", self.cfg.sysid)

    def _vehicle_faults(self, now: float) -> None:
        ap, inj = self.autopilot, self.faults
        assert inj is not None  # called only when the mock injects faults
        if inj.t0 is None and ap.armed and ap.behaviour == Behaviour.OFFBOARD:
            inj.start_clock(now)
            log.info("sysid %d: offboard: timed faults start (%s)", self.cfg.sysid, inj.spec)
        if inj.reboot_due(now):
            self.reboot(now)
        if inj.crash_due(now):
            raise VehicleCrash(f"sysid {self.cfg.sysid}: crash_at_s fault injection")

    def reboot(self, now: float) -> None:
        """Reboot the autopilot: time_boot_ms from zero, disarmed, on the ground below
        where it was (it fell), streams at their defaults; same sysid and socket."""
        x, y = self.autopilot.plant.position[:2]
        log.warning("sysid %d: REBOOT (fault injection) at ENU %.2f, %.2f", self.cfg.sysid, x, y)
        ap = MockAutopilot(self.cfg, now, self.rng, self.params.settings)
        ap.arm_failures = self.params.arm_failures()
        ap.plant.x[0], ap.plant.x[3] = x, y
        ap.plant.settle_on_ground()
        ap._hold_here()
        self.autopilot = ap
        self.telemetry = Telemetry(ap, self.mav, self.cfg, self.rng, now)
        self.telemetry.epoch = self.stream_epoch
        self._inbox.clear()

    # --- receive -------------------------------------------------------------------------

    def _receive(self, now: float) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from an earlier send, and the like
                return
            try:
                msgs = self._parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - pymavlink raises on some garbage
                msgs = []
                self._parser = self._new_parser()
            msgs = [m for m in msgs if m.get_type() != "BAD_DATA"]
            if msgs and self.endpoint.listen:
                # a peer is who sent a valid packet (signed, when signing is required), never
                # just any datagram: a flood of strangers cannot make the mock talk to them
                peer = addr[:2]
                if peer not in self.peers:
                    log.info("sysid %d: ground station at %s:%d", self.cfg.sysid, *peer)
                    if len(self.peers) >= MAX_PEERS:
                        del self.peers[min(self.peers, key=self.peers.__getitem__)]
                self.peers[peer] = now
            for msg in msgs:
                if self._latency > 0:
                    self._inbox.append((now + self._latency, msg))
                else:
                    self._handle(msg, now)

    def _for_me(self, target_system: int, target_component: int) -> bool:
        return target_system in (0, self.cfg.sysid) and target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)

    def _handle(self, msg: mavlink.MAVLink_message, now: float) -> None:
        """Act on one received message; never raises (a message that makes a handler
        fail is logged once per type and, if a command, answered MAV_RESULT_FAILED)."""
        try:
            self._dispatch(msg, now)
        except Exception:  # one bad message must not stop the vehicle
            self.handler_errors += 1
            t = msg.get_type()
            if t not in self._handler_errors:
                self._handler_errors.add(t)
                log.exception("sysid %d: %s could not be handled (reported once per type)", self.cfg.sysid, t)
            if t in ("COMMAND_LONG", "COMMAND_INT"):
                try:
                    ack = self.mav.command_ack_encode(
                        msg.command, mavlink.MAV_RESULT_FAILED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                    self._queue([ack], now, lossy=False)
                except Exception:  # noqa: BLE001
                    pass

    def _dispatch(self, msg: mavlink.MAVLink_message, now: float) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                self.autopilot.gcs_heartbeat(now)
            key = (msg.get_srcSystem(), msg.get_srcComponent())
            if key not in self.gcs_seen:
                self.gcs_seen.add(key)
                log.info("sysid %d: heartbeat from %d/%d", self.cfg.sysid, *key)
        elif t == "SET_ATTITUDE_TARGET":
            if self._for_me(msg.target_system, msg.target_component):
                self.autopilot.attitude_setpoint(msg.type_mask, tuple(msg.q), msg.thrust, now)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_me(msg.target_system, msg.target_component):
                self.autopilot.local_setpoint(
                    msg.type_mask,
                    msg.coordinate_frame,
                    (msg.x, msg.y, msg.z),
                    (msg.vx, msg.vy, msg.vz),
                    msg.yaw,
                    msg.yaw_rate,
                    now,
                )
        elif t == "TIMESYNC":
            # a request (tc1 = 0): answer with our boot clock, through the same send path,
            # loss, delay and jitter as the telemetry (so the station's estimate is honest);
            # the message has no target: every vehicle on the link answers, as PX4 does
            if msg.tc1 == 0:
                self._queue(self.telemetry.timesync_answer(msg.ts1, now), now, lossy=True)
        elif t == "FILE_TRANSFER_PROTOCOL":
            if self._for_me(msg.target_system, msg.target_component):
                answer = ftp.reply(bytes(msg.payload))
                if answer is not None:
                    self._queue(
                        [
                            self.mav.file_transfer_protocol_encode(
                                0, msg.get_srcSystem(), msg.get_srcComponent(), list(answer)
                            )
                        ],
                        now,
                        lossy=True,
                    )
        elif t == "COMMAND_LONG":
            if self._for_me(msg.target_system, msg.target_component):
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
                self._command(msg, msg.command, params, None, now)
        elif t == "COMMAND_INT":
            if self._for_me(msg.target_system, msg.target_component):
                params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
                self._command(msg, msg.command, params, msg.frame, now)
        elif t in _PARAM_MESSAGES:
            if self._for_me(msg.target_system, msg.target_component):
                self._param(msg, t, now)
        elif t in MISSION_MESSAGES:
            if self._for_me(msg.target_system, msg.target_component):
                self._queue(mission_answer(msg, self.mav), now, lossy=False)

    def _command(
        self, msg: mavlink.MAVLink_message, cmd: int, p: tuple[float, ...], frame: int | None, now: float
    ) -> None:
        ap = self.autopilot
        follow_up: list[mavlink.MAVLink_message] = []
        if cmd == CMD_ARM_DISARM:
            result = ap.arm_disarm(p[0], p[1], now)
        elif cmd == CMD_DO_SET_MODE:
            result = ap.set_mode(p[0], p[1], p[2], now)
        elif cmd == CMD_NAV_TAKEOFF:
            relative = None
            if frame is not None:
                relative = True if frame in RELATIVE_FRAMES else (False if frame in AMSL_FRAMES else None)
            result = ap.takeoff(p[6], relative, now)
        elif cmd == CMD_NAV_LAND:
            result = ap.land(now)
        elif cmd == CMD_NAV_RTL:
            result = ap.return_to_launch(now)
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            mid = _message_id(p[0])
            result = self.telemetry.set_interval(mid, p[1], now)
            if result == ACCEPTED:
                log.info("sysid %d: message %d interval %.0f us", self.cfg.sysid, mid, p[1])
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            mid = _message_id(p[0])
            if 0 <= mid <= 0xFFFF:  # MESSAGE_INTERVAL.message_id is 16 bits
                result = ACCEPTED
                follow_up = [self.mav.message_interval_encode(mid, self.telemetry.get_interval_us(mid))]
            else:
                result = DENIED
        elif cmd == CMD_REQUEST_MESSAGE:
            mid = _message_id(p[0])
            if mid in REQUESTABLE:
                result = ACCEPTED
                follow_up = self.telemetry.build(mid, now)
            else:
                result = DENIED
        elif cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = ACCEPTED
            follow_up = self.telemetry.build(AUTOPILOT_VERSION, now)
        else:
            result = UNSUPPORTED
        if result != ACCEPTED:
            log.info("sysid %d: command %d -> result %d", self.cfg.sysid, cmd, result)
        ack = self.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        self._queue([ack, *follow_up], now, lossy=False)

    def _param(self, msg: mavlink.MAVLink_message, t: str, now: float) -> None:
        """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (:mod:`gcs.mock.params.store`)."""
        store = self.params
        if t == "PARAM_REQUEST_LIST":
            answer = store.handle_list()
        elif t == "PARAM_REQUEST_READ":
            answer = store.handle_read(_param_name(msg.param_id), int(msg.param_index))
        else:
            answer = store.handle_set(_param_name(msg.param_id), float(msg.param_value), int(msg.param_type))
            self.autopilot.arm_failures = store.arm_failures()
        out = [store.value_message(self.mav, i, index) for i, index in answer.values]
        if answer.text is not None:
            severity = mavlink.MAV_SEVERITY_INFO if store.table.style == "px4" else mavlink.MAV_SEVERITY_WARNING
            out.append(self.mav.statustext_encode(severity, answer.text.encode("ascii", "replace")[:50]))
        if out:
            self._queue(out, now, lossy=True)

    # --- send ------------------------------------------------------------------------------

    def _send_telemetry(self, now: float) -> None:
        msgs = self.telemetry.due(now)
        for severity, text in self.autopilot.events:
            msgs.append(self.mav.statustext_encode(severity, text.encode("ascii", "replace")[:50]))
        self.autopilot.events.clear()
        if msgs:
            self._queue(msgs, now, lossy=True)

    def _queue(self, msgs: list[mavlink.MAVLink_message], now: float, lossy: bool) -> None:
        """Encode ``msgs`` and schedule them; all or none (a message that cannot be
        encoded raises before any of them is queued: an ACK never precedes a failure)."""
        bufs = []
        for m in msgs:
            self.mav.send(m)
            bufs.append(self._outbox.packets.pop())
        for buf in bufs:
            if lossy and self.cfg.loss > 0 and self.rng.random() < self.cfg.loss:
                self.packets_dropped += 1
                continue
            if self.faults is not None:
                for t, b in self.faults.outgoing(buf, now + self._latency, now):
                    heapq.heappush(self._sendq, (t, next(self._seq), b, b is not buf))
            else:
                heapq.heappush(self._sendq, (now + self._latency, next(self._seq), buf, False))
        self._flush(now)

    def _destinations(self, now: float) -> list[tuple[str, int]]:
        if not self.endpoint.listen:
            return [(self.endpoint.host, self.endpoint.port)]
        for addr, seen in list(self.peers.items()):
            if now - seen > PEER_TIMEOUT_S:
                del self.peers[addr]
        return list(self.peers)

    def _flush(self, now: float) -> None:
        """Send every packet due by ``now``, in due order, packed into datagrams
        (:func:`pack_datagrams`, ``MockConfig.datagram_bytes``)."""
        q = self._sendq
        if not q or q[0][0] > now:
            return
        due: list[tuple[bytes, bool]] = []
        while q and q[0][0] <= now:
            item = heapq.heappop(q)
            due.append((item[2], item[3]))
        dests = self._destinations(now)
        for datagram in pack_datagrams(due, self.cfg.datagram_bytes):
            for addr in dests:
                try:
                    self.sock.sendto(datagram, addr)
                except OSError:  # nobody listening yet, buffer full: a lost datagram
                    pass


def pack_datagrams(packets: list[tuple[bytes, bool]], limit: int) -> list[bytes]:
    """The UDP datagrams that carry ``packets`` ((bytes, alone) in send order): runs of
    consecutive packets joined while the datagram stays within ``limit`` bytes; a packet
    marked ``alone``, or longer than ``limit``, gets a datagram of its own. ``limit`` 0:
    one packet per datagram. The bytes, in order, are the packets' bytes, in order."""
    if limit <= 0:
        return [b for b, _ in packets]
    out: list[bytes] = []
    run: list[bytes] = []
    size = 0
    for b, alone in packets:
        if alone or size + len(b) > limit:
            if run:
                out.append(b"".join(run))
                run, size = [], 0
            if alone or len(b) > limit:
                out.append(b)
                continue
        run.append(b)
        size += len(b)
    if run:
        out.append(b"".join(run))
    return out
