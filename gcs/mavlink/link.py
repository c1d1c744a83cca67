"""One MAVLink link (UDP, TCP or serial) as an asyncio-friendly object.

The MAVLink wire version (MAVLink 2) and dialect are chosen in :mod:`gcs.mavlink.dialect`;
this module re-exports its ``mavutil`` and the generated dialect module ``mavlink``.

Connection strings are pymavlink's / MAVProxy's: ``udpin:0.0.0.0:14550`` (listen; the
vehicle sends to us), ``udpout:192.168.1.10:14555`` (we send first), ``udpbcast:``,
``tcp:127.0.0.1:5760`` (connect), ``tcpin:0.0.0.0:5760`` (accept one client), a serial
device ``/dev/ttyUSB0,57600`` (or ``/dev/ttyUSB0`` with :attr:`LinkConfig.baud`).

Design:

* Receiving. UDP links are read in the event loop itself: ``loop.add_reader`` on the
  link's non-blocking socket; each wake-up drains every datagram that is ready (at most
  ``_MAX_BATCH``), parses them with :class:`gcs.mavlink.receive.PacketParser` (pymavlink's
  messages and checks, CRC and signing, with the connection's own ``MAVLink`` codec;
  every exception caught and counted), stamps each message with
  the receive time (:func:`gcs.mavlink.clock.unix_now` and ``time.monotonic()``, seconds), writes it to the
  tlog (every parsed packet, including unknown message ids; corrupt bytes, and packets
  of a bound system id from another address, are only counted) and calls the
  listeners at once. No thread per link: a station with 20
  links used to have 20 reader threads, and each ``sendto`` or tlog write of the
  command tick handed the GIL to one of them. Stream links (TCP, serial), whose
  descriptor changes on reconnect, keep one reader thread each: it waits in
  ``select``, parses the same way and hands each batch to the event loop with ONE
  ``loop.call_soon_threadsafe`` (further batches coalesce while one is pending).
  Listeners always run in the event loop thread.
* UDP datagrams are framed independently: bytes left over at the end of a datagram
  (a truncated or corrupt packet) are counted and dropped so they cannot swallow the
  next, valid datagram. Every system id is bound to the address it first proved itself
  from (a valid signature with signing on, else its first HEARTBEAT); its packets from
  any other address are dropped and counted, and the source is reported once
  (:mod:`gcs.mavlink.peers`, :meth:`Link.on_sender_event`). On ``udpin`` a message with
  a ``target_system`` goes only to the address of that system, other messages
  (HEARTBEAT, TIMESYNC) to every bound address; senders that proved nothing never
  receive anything and cannot displace a bound one. Several vehicles can therefore
  share one ``udpin`` port.
* Sending is thread-safe: :meth:`Link.send` packs once (sequence number, signing) under
  a lock, passes the bytes to the tlog, then writes them. The sequence number comes
  from the link's :class:`SendSequence`: links given one sequence (a station's links)
  number their packets from one counter, as MAVLink numbers a component's packets, so a
  log or router that sees all of them reads a gap-free sequence per source (see
  :class:`SendSequence` for what each vehicle then sees). :func:`send_all` (and
  :class:`SendBatch`, which collects a command tick's messages) does the same for many
  messages on many links with one tlog write for all of them. Neither raises on I/O
  errors (they are counted); they raise only for a message that cannot be encoded.
* A silent peer never closes a link. TCP links reconnect by themselves.
"""

from __future__ import annotations

import asyncio
import logging
import select
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

from ..errors import GcsError
from .clock import boot_ms, unix_now, unix_of
from .dialect import mavlink, mavutil  # re-exported: __all__
from .peers import SenderEvent, SenderTable
from .receive import PacketParser

if TYPE_CHECKING:
    from .tlog import TlogWriter

__all__ = [
    "Link",
    "LinkConfig",
    "LinkError",
    "LinkCounters",
    "Received",
    "SendBatch",
    "SendSequence",
    "Subscription",
    "mavlink",
    "mavutil",
    "open_link",
    "send_all",
]

log = logging.getLogger(__name__)

MAV_COMP_ID_MISSIONPLANNER = 190
"""Component id of a ground station (MAV_COMP_ID_MISSIONPLANNER)."""

_UDP_MAX = 65535
_STREAM_CHUNK = 4096
_new_tuple = tuple.__new__
_MAX_BATCH = 512
"""Most datagrams/chunks drained per wake-up before the batch is delivered."""


class LinkError(GcsError):
    """A link cannot be opened; the message names the connection string."""


@dataclass(frozen=True)
class LinkConfig:
    """How a link identifies itself and sizes its buffers."""

    source_system: int = 255
    """Our MAVLink system id (a ground station: 255 by convention)."""
    source_component: int = MAV_COMP_ID_MISSIONPLANNER
    """Our MAVLink component id (190, MAV_COMP_ID_MISSIONPLANNER)."""
    rcvbuf_bytes: int = 4 * 1024 * 1024
    """Requested SO_RCVBUF of UDP sockets in bytes (the Linux default holds ~256 small
    datagrams, docs/method.md §10). The kernel caps it at net.core.rmem_max."""
    baud: int = 57600
    """Serial baud rate when the connection string does not give one."""
    tcp_retries: int = 3
    """Connection attempts of ``tcp:`` links before opening fails."""
    tcp_reconnect_delay_s: float = 0.5
    """Seconds between TCP connection attempts."""
    name: str | None = None
    """Name in logs and reports (default: the connection string)."""
    allow_address_change: bool = False
    """UDP: let an unsigned vehicle move to a new address (a HEARTBEAT from it after its
    bound address was silent 2 s); without it only a valid signature moves a vehicle."""
    max_unverified_peers: int = 64
    """UDP: senders bound to no system kept for the counts (least recently heard evicted)."""

    def __post_init__(self) -> None:
        if not 1 <= self.source_system <= 255:
            raise ValueError(f"source_system must be 1..255, got {self.source_system}")
        if not 0 <= self.source_component <= 255:
            raise ValueError(f"source_component must be 0..255, got {self.source_component}")
        if self.max_unverified_peers < 1:
            raise ValueError(f"max_unverified_peers must be >= 1, got {self.max_unverified_peers}")
        if self.rcvbuf_bytes < 0 or self.baud <= 0 or self.tcp_retries < 0 or self.tcp_reconnect_delay_s < 0:
            raise ValueError("rcvbuf_bytes, tcp_retries, tcp_reconnect_delay_s must be >= 0 and baud > 0")


class SendSequence:
    """The MAVLink packet sequence (``seq``, 0..255) of one sending component, shared by
    every link it speaks on; thread-safe.

    MAVLink's ``seq`` is the sender's: "components increment value for each message
    sent". A station flying five vehicles on five links therefore numbers its packets
    from ONE counter; with a counter per link, its flight log (and any router or sniffer
    that sees more than one link) interleaves five sequences under one (sysid, compid)
    and pymavlink's ``mavloss.py`` reads 99.5 % of the station's packets as lost (a
    five-vehicle dry run).

    What each vehicle sees: the station's sequence with a gap wherever the station spoke
    to another vehicle, just as a vehicle behind a MAVLink router or on a shared radio
    (or on a ``udpin`` link that several vehicles share) sees it. That is harmless: PX4
    and ArduPilot decide a ground-station loss by HEARTBEAT timeout (COM_DL_LOSS_T,
    FS_GCS_TIMEOUT), never by sequence; the gaps only raise their rx-loss diagnostics
    for the GCS (``mavlink status``, the MAV log's drop count), which already mix every
    source on a channel. The station's own loss figures are of the vehicles' sequences.

    Held by :func:`send_all` from numbering a batch's packets until their tlog records
    are written, so the log holds each source's packets in sequence order even when
    several threads send on links sharing one sequence.
    """

    __slots__ = ("_lock", "value")

    def __init__(self, start: int = 0) -> None:
        if not 0 <= start <= 255:
            raise ValueError(f"start must be 0..255, got {start}")
        self.value = start
        """The sequence number the next packet gets (0..255)."""
        self._lock = threading.Lock()

    def take(self) -> int:
        """The next packet's number, advancing the counter; call with the lock held
        (:func:`send_all` holds it)."""
        seq = self.value
        self.value = (seq + 1) % 256
        return seq


class Received(NamedTuple):
    """A message as it arrived."""

    msg: Any
    """The pymavlink message (``msg._timestamp`` is also set to :attr:`time`)."""
    time: float
    """Receive time, seconds since the Unix epoch (the station's clock, :mod:`gcs.mavlink.clock`)."""
    monotonic: float
    """Receive time on ``time.monotonic()``, seconds (use this for ages and rates)."""


@dataclass(frozen=True)
class LinkCounters:
    """Counters of one link (a snapshot)."""

    messages_received: int
    """Valid messages delivered."""
    bytes_received: int
    """Bytes read from the transport."""
    bad_packets: int
    """Corrupt packets: bad CRC or length, garbage bytes, truncated datagrams."""
    parse_errors: int
    """Exceptions raised by the parser (caught)."""
    unknown_message_ids: int
    """Packets with a message id the dialect does not know (logged, not delivered)."""
    read_errors: int
    """Transport read errors (caught; the reader retries)."""
    messages_sent: int
    """Messages handed to the transport."""
    send_errors: int
    """Sends that failed in the transport."""
    sends_without_peer: int
    """Sends dropped because no peer is known yet (``udpin`` before the first packet)."""
    foreign_dropped: int = 0
    """UDP: packets of a bound system id from another address, dropped (not logged)."""


class Subscription:
    """Handle of a listener; :meth:`cancel` removes it (also a context manager)."""

    def __init__(self, link: Link, callback: Callable[[Received], None], types: frozenset[str] | None) -> None:
        self._link = link
        self.callback = callback
        self.types = types

    def cancel(self) -> None:
        """Stop delivering to this listener. Idempotent."""
        self._link._unsubscribe(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.cancel()


# -- transports ------------------------------------------------------------------
class _Transport(ABC):
    """Reads and writes bytes of one pymavlink connection without its message layer."""

    datagrams = False
    """True if every read returns whole packets (UDP)."""

    @abstractmethod
    def fileno(self) -> int | None:
        """The descriptor to wait on, or None if the transport must be polled."""

    @abstractmethod
    def read_ready(self) -> list[tuple[bytes, Any]]:
        """Everything readable now, as (bytes, sender address or None)."""

    @abstractmethod
    def write(self, buf: bytes, target_system: int) -> int:
        """Write to the peer(s); return the number of destinations reached."""

    @abstractmethod
    def reachable(self, target_system: int) -> bool:
        """True if :meth:`write` has somebody to write to (a known peer, a connection)."""

    def local_address(self) -> Any:
        """The local socket address, where there is one."""
        return None


class _UdpTransport(_Transport):
    datagrams = True

    def __init__(self, conn: Any, rcvbuf: int, senders: SenderTable) -> None:
        self.sock: socket.socket = conn.port
        self.server = bool(conn.udp_server)
        self.broadcast = bool(getattr(conn, "broadcast", False))
        self.dest: tuple[str, int] | None = None
        if not self.server:
            host, port = conn.destination_addr
            self.dest = (socket.gethostbyname(host), int(port))
        self.senders = senders
        self.rcvbuf = _raise_rcvbuf(self.sock, rcvbuf) if rcvbuf else 0
        self.sock.setblocking(False)

    def fileno(self) -> int | None:
        return self.sock.fileno()

    def read_ready(self) -> list[tuple[bytes, Any]]:
        out: list[tuple[bytes, Any]] = []
        recvfrom = self.sock.recvfrom
        while len(out) < _MAX_BATCH:
            try:
                data, addr = recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP port unreachable on a connected socket
                continue
            out.append((data, addr))
            self.senders.seen(addr)
            if self.broadcast and not self.server:
                self.dest, self.broadcast = addr, False
        return out

    def reachable(self, target_system: int) -> bool:
        if not self.server:
            return self.dest is not None
        return bool(self.senders.bound)

    def write(self, buf: bytes, target_system: int) -> int:
        if not self.server:
            if self.dest is None:
                return 0
            self.sock.sendto(buf, self.dest)
            return 1
        if target_system:
            addr = self.senders.address_of(target_system)
            if addr is not None:
                self.sock.sendto(buf, addr)
                return 1
        n = 0
        error: OSError | None = None
        for addr in self.senders.destinations():
            try:
                self.sock.sendto(buf, addr)
                n += 1
            except OSError as err:  # one unreachable peer must not starve the others
                error = err
        if n == 0 and error is not None:
            raise error
        return n

    def local_address(self) -> Any:
        try:
            return self.sock.getsockname()
        except OSError:
            return None


class _TcpServerTransport(_Transport):
    """``tcpin:``: accept one client at a time; go back to listening when it leaves."""

    def __init__(self, conn: Any) -> None:
        self.listen: socket.socket = conn.listen
        self.client: socket.socket | None = None

    def fileno(self) -> int | None:
        sock = self.client or self.listen
        try:
            return sock.fileno()
        except OSError:
            return None

    def read_ready(self) -> list[tuple[bytes, Any]]:
        if self.client is None:
            try:
                client, _ = self.listen.accept()
            except (BlockingIOError, InterruptedError):
                return []
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client = client
            return []
        try:
            data = self.client.recv(_STREAM_CHUNK)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:  # EOF or reset: wait for the next client
            self.drop_client()
            return []
        return [(data, None)]

    def drop_client(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            finally:
                self.client = None

    def reachable(self, target_system: int) -> bool:
        return self.client is not None

    def write(self, buf: bytes, target_system: int) -> int:
        if self.client is None:
            return 0
        self.client.sendall(buf)
        return 1

    def local_address(self) -> Any:
        try:
            return self.listen.getsockname()
        except OSError:
            return None


def _quiet_tcp_reconnect(conn: Any, name: str) -> None:
    """Make a pymavlink TCP client reconnect without printing.

    pymavlink prints "Attempting reconnect" (and retries with sleeps, in the caller's
    thread) on every failed read or write of a dead TCP link: dozens of lines on the
    operator's terminal for one lost vehicle. Here a lost connection is logged once
    (``gcs.link`` warning), each later attempt is one short connect at most every
    ``reconnect_delay`` s, silent, and the return of the link is logged once."""
    state = {"down": False, "next": 0.0}
    delay = max(float(getattr(conn, "reconnect_delay", 0.5)), 0.1)

    def reconnect() -> None:
        if not conn.autoreconnect:
            return
        if conn.port is not None:
            try:
                conn.port.close()
            except OSError:
                pass
            conn.port = None
        if not state["down"]:
            state["down"] = True
            log.warning("link %s: TCP connection lost; reconnecting every %.1f s", name, delay)
        now = time.monotonic()
        if now < state["next"]:
            return
        state["next"] = now + delay
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(min(delay, 0.5))
        try:
            sock.connect(conn.destination_addr)
        except OSError:
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_TCP, socket.TCP_NODELAY, 1)
        conn.port = sock
        state["down"] = False
        log.warning("link %s: TCP connection back", name)

    conn.reconnect = reconnect
    conn.handle_disconnect = reconnect
    conn.handle_eof = reconnect


class _StreamTransport(_Transport):
    """TCP client (reconnected quietly, :func:`_quiet_tcp_reconnect`), Unix socket or serial port."""

    def __init__(self, conn: Any, name: str = "") -> None:
        self.conn = conn
        self.serial = conn.__class__.__name__ == "mavserial"
        if conn.__class__.__name__ == "mavtcp":
            _quiet_tcp_reconnect(conn, name or str(getattr(conn, "destination_addr", "")))

    def fileno(self) -> int | None:
        port = getattr(self.conn, "port", None)
        try:
            return port.fileno() if port is not None else None
        except (OSError, ValueError, AttributeError):
            return None

    def read_ready(self) -> list[tuple[bytes, Any]]:
        if self.conn.__class__.__name__ == "mavtcp" and self.conn.port is None:
            self.conn.reconnect()  # quiet and rate-limited (_quiet_tcp_reconnect)
            if self.conn.port is None:
                return []
        data = self.conn.recv(_STREAM_CHUNK)
        if not data:
            return []
        return [(bytes(data) if not isinstance(data, bytes) else data, None)]

    def reachable(self, target_system: int) -> bool:
        return getattr(self.conn, "port", None) is not None

    def write(self, buf: bytes, target_system: int) -> int:
        port = getattr(self.conn, "port", None)
        if port is None:
            return 0
        if self.serial:
            port.write(buf)
        else:
            port.sendall(buf)
        return 1

    def local_address(self) -> Any:
        port = getattr(self.conn, "port", None)
        try:
            return port.getsockname() if isinstance(port, socket.socket) else None
        except OSError:
            return None


_NET_SCHEMES = ("udpin:", "udpout:", "udpbcast:", "udp:", "tcp:", "tcpin:")


def _check_url(url: str) -> None:
    """Reject a malformed ``scheme:host:port`` before pymavlink half-opens a socket."""
    for scheme in _NET_SCHEMES:
        if url.startswith(scheme):
            host, sep, port = url[len(scheme) :].rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
                raise LinkError(f"link {url}: expected {scheme}HOST:PORT with a port 0..65535")
            return


def _raise_rcvbuf(sock: socket.socket, want: int) -> int:
    """Ask for ``want`` bytes of receive buffer; return what the kernel granted."""
    got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, want)
        except OSError:
            continue
        got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if got >= want:
            break
    if got < want:
        log.warning("UDP receive buffer is %d bytes, asked for %d; raise net.core.rmem_max to avoid drops", got, want)
    return got


# -- the link ----------------------------------------------------------------------
class Link:
    """A MAVLink connection delivering into an asyncio loop (read by the loop itself for UDP,
    by a reader thread for stream links)."""

    def __init__(
        self,
        url: str,
        config: LinkConfig | None = None,
        *,
        tlog: TlogWriter | None = None,
        sequence: SendSequence | None = None,
    ) -> None:
        """Open the connection (sockets are bound / connected here; no reading yet).

        ``sequence``: the packet sequence shared with the other links of the same
        sender (default: one of its own). Call :meth:`start` from the event loop to
        begin delivering messages. Raises :class:`LinkError` naming ``url`` if the
        connection cannot be opened.
        """
        self.url = url
        """The connection string."""
        self.config = config or LinkConfig()
        """Identity and buffer settings."""
        self.name = self.config.name or url
        """Name in logs and reports."""
        self.tlog = tlog
        """Where every packet in and out is logged (may be None)."""
        self.sequence = sequence if sequence is not None else SendSequence()
        """Where the sequence numbers of the packets sent come from."""
        c = self.config
        kwargs: dict[str, Any] = {"source_system": c.source_system, "source_component": c.source_component}
        if url.startswith("tcp:"):
            kwargs.update(autoreconnect=True, retries=c.tcp_retries, reconnect_delay=c.tcp_reconnect_delay_s)
        elif not url.startswith(("udp", "tcpin:", "uds:", "unix:", "mcast:", "ws")):
            kwargs.update(baud=c.baud, autoreconnect=True)
        _check_url(url)
        try:
            self._conn = mavutil.mavlink_connection(url, **kwargs)
        except ModuleNotFoundError as err:
            raise LinkError(f"link {url}: serial links need pyserial ({err}); pip install pyserial") from err
        except (OSError, ValueError) as err:
            raise LinkError(f"link {url}: cannot open ({err})") from err
        self._mav = self._conn.mav
        self._mav.robust_parsing = True
        self._parser = PacketParser(self._mav)
        self._mav.srcSystem = c.source_system
        self._mav.srcComponent = c.source_component
        kind = self._conn.__class__.__name__
        self.senders = SenderTable(max_unverified=c.max_unverified_peers, allow_address_change=c.allow_address_change)
        """Which address speaks for which system id (UDP links; see :mod:`gcs.mavlink.peers`)."""
        if kind == "mavudp":
            self._transport: _Transport = _UdpTransport(self._conn, c.rcvbuf_bytes, self.senders)
        elif kind == "mavtcpin":
            self._transport = _TcpServerTransport(self._conn)
        else:
            self._transport = _StreamTransport(self._conn, self.name)

        self._send_lock = threading.Lock()
        self._listeners: list[Subscription] = []
        self._by_type: dict[str, list[Subscription]] = {}
        self._broken: set[int] = set()
        self._sender_listeners: list[Callable[[SenderEvent], None]] = []
        self._pending: list[Received] = []
        self._pending_lock = threading.Lock()
        self._drain_scheduled = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._reader_fd: int | None = None
        """Descriptor the event loop reads (UDP links), while registered."""
        self._reader_registered = False
        self._stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._closed = False
        self.last_receive_monotonic: float | None = None
        """``time.monotonic()`` of the last valid message, or None."""
        # counters (written by the reader, in the loop or its thread, or under the send lock)
        self._n_rx = self._n_bytes = self._n_bad = self._n_perr = self._n_unknown = self._n_rerr = 0
        self._n_tx = self._n_terr = self._n_nopeer = self._n_foreign = 0
        self._warned_read = False
        self._warned_send = False

    # -- lifecycle ---------------------------------------------------------------
    def start(self, loop: asyncio.AbstractEventLoop | None = None) -> Link:
        """Start receiving into ``loop`` (default: the running loop): a UDP link is read
        by the loop itself (``add_reader``), a stream link by its reader thread."""
        if self._closed:
            raise RuntimeError(f"link {self.name}: closed")
        if self._thread is not None or self._reader_fd is not None:
            return self
        self._loop = loop or asyncio.get_running_loop()
        fd = self._transport.fileno() if self._transport.datagrams else None
        if fd is not None:
            self._reader_fd = fd
            self._in_loop(self._add_reader)
            return self
        self._thread = threading.Thread(target=self._reader, name=f"mavlink-rx {self.name}", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 2.0) -> None:
        """Stop receiving and close the connection. Idempotent; from any thread."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._reader_registered:  # before the socket closes: its descriptor number may be reused
            self._in_loop(self._remove_reader, timeout)
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        with self._send_lock:
            if isinstance(self._transport, _TcpServerTransport):
                self._transport.drop_client()
            try:
                self._conn.close()
            except Exception:  # noqa: BLE001 - closing must not fail
                pass
        for s in (self._wake_r, self._wake_w):
            s.close()

    async def aclose(self) -> None:
        """:meth:`close` without blocking the event loop."""
        self._in_loop(self._remove_reader)  # here, in the loop thread, before the socket closes
        await asyncio.to_thread(self.close)

    async def __aenter__(self) -> Link:
        return self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    @property
    def is_open(self) -> bool:
        """True until :meth:`close`."""
        return not self._closed

    @property
    def receiving(self) -> bool:
        """True while messages are being read: the event loop watches the socket (UDP),
        or the reader thread runs (stream links)."""
        if self._closed:
            return False
        if self._reader_fd is not None:  # registered, or back in 0.1 s after a read error
            return True
        return self._thread is not None and self._thread.is_alive()

    @property
    def local_address(self) -> Any:
        """The local socket address (host, port) of network links, else None."""
        return self._transport.local_address()

    @property
    def rcvbuf_bytes(self) -> int:
        """SO_RCVBUF the kernel granted (UDP; Linux reports twice the usable size), else 0."""
        return getattr(self._transport, "rcvbuf", 0)

    @property
    def udp_peers(self) -> list[Any]:
        """Addresses bound to a system on a ``udpin`` link, where it sends (or the
        destination of ``udpout``)."""
        t = self._transport
        if isinstance(t, _UdpTransport):
            return t.senders.destinations() if t.server else ([t.dest] if t.dest else [])
        return []

    def expect_system(self, sysid: int) -> None:
        """Only the system ids named so (if any is) bind to an address on this link."""
        self.senders.expect(sysid)

    def bind_signed_only(self, on: bool = True) -> None:
        """Only packets with a valid signature bind a system to an address, or move it."""
        self.senders.signed_binding = on

    def on_sender_event(self, callback: Callable[[SenderEvent], None]) -> None:
        """Call ``callback(event)`` in the event loop when a source is ignored for
        speaking with a bound system id, or a system moves (:mod:`gcs.mavlink.peers`)."""
        self._sender_listeners = [*self._sender_listeners, callback]

    @property
    def mav(self) -> Any:
        """The pymavlink ``MAVLink`` object: use its ``*_encode`` methods to build messages."""
        return self._mav

    @property
    def source_system(self) -> int:
        """Our system id on this link."""
        return self.config.source_system

    @property
    def source_component(self) -> int:
        """Our component id on this link."""
        return self.config.source_component

    def time_boot_ms(self) -> int:
        """Milliseconds since the station started, modulo 2**32 (for ``time_boot_ms``
        fields; the same clock on every link, :func:`gcs.mavlink.clock.boot_ms`)."""
        return boot_ms()

    def setup_signing(
        self,
        secret_key: bytes,
        *,
        sign_outgoing: bool = True,
        allow_unsigned_callback: Callable[[Any, int], bool] | None = None,
        link_id: int | None = None,
    ) -> None:
        """Enable MAVLink 2 signing (pymavlink semantics).

        Beware (docs/method.md §10): the callback is consulted for badly signed packets too, so a
        permissive callback lets a wrong key through.
        """
        with self._send_lock:
            self._conn.setup_signing(
                secret_key,
                sign_outgoing=sign_outgoing,
                allow_unsigned_callback=allow_unsigned_callback,
                link_id=link_id,
            )

    @property
    def counters(self) -> LinkCounters:
        """A snapshot of the link counters."""
        return LinkCounters(
            self._n_rx,
            self._n_bytes,
            self._n_bad,
            self._n_perr,
            self._n_unknown,
            self._n_rerr,
            self._n_tx,
            self._n_terr,
            self._n_nopeer,
            self._n_foreign,
        )

    # -- sending -----------------------------------------------------------------
    def send(self, msg: Any) -> bool:
        """Encode ``msg`` once, log it and write it; thread-safe, never raises on I/O.

        A message with a non-zero ``target_system`` goes only to that system's address
        on ``udpin`` links when it is known. Returns True if at least one peer was
        written to. Raises ``ValueError`` if the message cannot be encoded (a bug).
        (:func:`send_all` with one message.)
        """
        return send_all(((self, msg),))[0]

    def _pack(self, msg: Any) -> bytes:
        """Encode ``msg`` with the next number of :attr:`sequence` (and signature);
        under the send lock and the sequence's lock."""
        seq = self.sequence.value
        self._mav.seq = seq
        try:
            buf = bytes(msg.pack(self._mav))
        except Exception as err:  # struct.error, TypeError: wrong field values
            raise ValueError(f"link {self.name}: cannot encode {msg.get_type()}: {err}") from err
        self.sequence.take()
        self._mav.seq = self.sequence.value
        self._mav.total_packets_sent += 1
        self._mav.total_bytes_sent += len(buf)
        return buf

    def _transmit(self, buf: bytes, target: int) -> bool:
        """Write packed bytes to the peer(s), counting the outcome; under the send lock."""
        try:
            n = self._transport.write(buf, target)
        except OSError as err:
            self._n_terr += 1
            if not self._warned_send:
                self._warned_send = True
                log.warning("link %s: send failed (%s); counting and continuing", self.name, err)
            return False
        if n == 0:
            self._n_nopeer += 1
            return False
        self._n_tx += 1
        return True

    # -- receiving -----------------------------------------------------------------
    def subscribe(self, callback: Callable[[Received], None], types: Iterable[str] | None = None) -> Subscription:
        """Call ``callback(received)`` in the event loop for every message (or only the
        message type names in ``types``, e.g. ``{"COMMAND_ACK"}``)."""
        sub = Subscription(self, callback, frozenset(types) if types is not None else None)
        if sub.types is None:
            self._listeners = [*self._listeners, sub]
        else:
            for t in sub.types:
                self._by_type[t] = [*self._by_type.get(t, ()), sub]
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        if sub.types is None:
            self._listeners = [s for s in self._listeners if s is not sub]
        else:
            for t in sub.types:
                rest = [s for s in self._by_type.get(t, ()) if s is not sub]
                if rest:
                    self._by_type[t] = rest
                else:
                    self._by_type.pop(t, None)

    async def wait_message(
        self,
        types: Iterable[str],
        predicate: Callable[[Any], bool] | None = None,
        timeout: float = 1.0,
    ) -> Received:
        """Wait for the next message of one of ``types`` accepted by ``predicate``.

        Raises ``TimeoutError`` after ``timeout`` seconds. To wait for a reply, prefer
        subscribing before sending the request (see :mod:`gcs.mavlink.commands`).
        """
        fut: asyncio.Future[Received] = asyncio.get_running_loop().create_future()

        def on(rx: Received) -> None:
            if not fut.done() and (predicate is None or predicate(rx.msg)):
                fut.set_result(rx)

        with self.subscribe(on, types):
            async with asyncio.timeout(timeout):
                return await fut

    def _dispatch(self) -> None:
        """Deliver what the reader thread queued (in the event loop)."""
        with self._pending_lock:
            batch, self._pending = self._pending, []
            self._drain_scheduled = False
        self._dispatch_batch(batch)

    def _dispatch_batch(self, batch: list[Received]) -> None:
        """Call the listeners with each message of ``batch`` (in the event loop)."""
        for rx in batch:
            subs = self._listeners
            typed = self._by_type.get(rx.msg.get_type())
            if typed:
                subs = subs + typed
            for sub in subs:
                try:
                    sub.callback(rx)
                except Exception:  # one consumer must not stop the others
                    if id(sub) not in self._broken:
                        self._broken.add(id(sub))
                        log.exception("link %s: listener %r failed (reported once)", self.name, sub.callback)

    def _deliver(self, batch: list[Received]) -> None:
        """Queue ``batch`` for the event loop (from the reader thread)."""
        with self._pending_lock:
            self._pending.extend(batch)
            if self._drain_scheduled:
                return
            self._drain_scheduled = True
        loop = self._loop
        try:
            if loop is not None:
                loop.call_soon_threadsafe(self._dispatch)
        except RuntimeError:  # event loop closed: nobody to deliver to
            self._stop.set()

    # -- reading in the event loop (UDP) ------------------------------------------------
    def _in_loop(self, fn: Callable[..., None], timeout: float = 2.0) -> None:
        """Run ``fn()`` in the event loop's thread: now if this is it (or the loop is not
        running), else through ``call_soon_threadsafe``, waiting at most ``timeout`` s."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop or not loop.is_running():
            fn()
            return
        done = threading.Event()

        def run() -> None:
            try:
                fn()
            finally:
                done.set()

        try:
            loop.call_soon_threadsafe(run)
        except RuntimeError:  # closed meanwhile
            return
        done.wait(timeout)

    def _add_reader(self) -> None:
        if self._closed or self._reader_fd is None or self._reader_registered or self._loop is None:
            return
        self._loop.add_reader(self._reader_fd, self._on_readable)
        self._reader_registered = True

    def _remove_reader(self) -> None:
        fd = self._reader_fd
        if self._reader_registered and fd is not None and self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(fd)
        self._reader_registered = False

    def _on_readable(self) -> None:
        """The loop's callback: drain, parse and deliver what the socket holds."""
        if self._closed:
            self._remove_reader()
            return
        errors = self._n_rerr
        out = self._read_batch()
        if self._n_rerr != errors and self._loop is not None:
            # a failing descriptor stays readable: do not spin, look again in 0.1 s
            self._remove_reader()
            self._loop.call_later(0.1, self._add_reader)
        if out:
            self._dispatch_batch(out)

    def _parse(
        self,
        data: bytes,
        addr: Any,
        t_wall: float,
        t_mono: float,
        out: list[Received],
        records: list[tuple[bytes, float]],
        events: list[SenderEvent],
    ) -> None:
        """Parse one datagram or chunk: valid messages to ``out``, every parsed packet's
        tlog record to ``records`` (except those of a bound system id from another
        address: dropped, counted, reported in ``events``)."""
        try:
            msgs, bad = self._parser.parse(data, self._transport.datagrams, t_wall)
        except Exception:  # noqa: BLE001 - a signing callback may raise: counted, like pymavlink's errors
            self._n_perr += 1
            self._parser.reset()
            return
        self._n_bad += bad
        admit = self.senders.admit if addr is not None else None  # (only UDP reads have an address)
        for m in msgs:
            h = m._header
            if admit is not None and not admit(h.srcSystem, addr, m._type, m._signed, t_mono, events):
                self._n_foreign += 1
                continue
            records.append((m._msgbuf, t_wall))
            if h.msgId < 0:  # MAVLink_unknown: logged, not delivered
                self._n_unknown += 1
                continue
            out.append(_new_tuple(Received, (m, t_wall, t_mono)))  # Received(...) without its Python __new__

    def _reader(self) -> None:
        """The reader thread of a stream link."""
        wake = self._wake_r
        transport = self._transport
        readable: list[int | socket.socket]
        while not self._stop.is_set():
            fd = transport.fileno()
            try:
                if fd is None:
                    readable, _, _ = select.select([wake], [], [], 0.2)
                    if not readable:
                        # tcpin/tcp between connections: let pymavlink (re)connect
                        self._read_in_thread()
                    continue
                watched: list[int | socket.socket] = [fd, wake]
                readable, _, _ = select.select(watched, [], [], 1.0)
            except (OSError, ValueError) as err:  # descriptor closed under us (reconnect)
                if self._stop.is_set():
                    break
                self._read_failed(err)
                self._stop.wait(0.1)
                continue
            if self._stop.is_set():
                break
            if readable and (len(readable) > 1 or readable[0] != wake):
                if not self._read_in_thread() and not transport.datagrams:
                    self._stop.wait(0.05)  # readable but empty: EOF on a stream, back off

    def _read_in_thread(self) -> bool:
        """One read of the reader thread; False if nothing was read (backs off after an error)."""
        errors = self._n_rerr
        out = self._read_batch()
        if self._n_rerr != errors:
            self._stop.wait(0.1)
        if out:
            self._deliver(out)
        return out is not None

    def _read_batch(self) -> list[Received] | None:
        """Read and parse everything ready now: the valid messages (maybe none), or
        None if nothing was read (transport errors are counted and read as nothing)."""
        try:
            chunks = self._transport.read_ready()
        except Exception as err:  # noqa: BLE001 - transport errors must not end the link
            self._read_failed(err)
            return None
        if not chunks:
            return None
        t_mono = time.monotonic()
        t_wall = unix_of(t_mono)
        out: list[Received] = []
        records: list[tuple[bytes, float]] = []
        events: list[SenderEvent] = []
        for data, addr in chunks:
            self._n_bytes += len(data)
            self._parse(data, addr, t_wall, t_mono, out, records, events)
        if records and self.tlog is not None:  # logged before any listener sees them
            self.tlog.write_many(records)
        if events:
            self._sender_events(events)
        if out:
            self._n_rx += len(out)
            self.last_receive_monotonic = t_mono
        return out

    def _sender_events(self, events: list[SenderEvent]) -> None:
        """Log and hand on the sender table's events (UDP: read in the event loop)."""
        for ev in events:
            log.warning("link %s: %s: %s", self.name, ev.kind, ev.detail)
            for cb in self._sender_listeners:
                try:
                    cb(ev)
                except Exception:  # a consumer must not stop the reading
                    log.exception("link %s: sender-event listener failed", self.name)

    def _read_failed(self, err: BaseException) -> None:
        self._n_rerr += 1
        if not self._warned_read:
            self._warned_read = True
            log.warning("link %s: read failed (%s); retrying", self.name, err)

    def __repr__(self) -> str:
        return f"Link({self.url!r}, sysid={self.source_system}, compid={self.source_component})"


def send_all(items: Sequence[tuple[Link, Any]]) -> list[bool]:
    """Send several messages, on one link or several, as one batch; thread-safe,
    never raises on I/O. Returns, per message, what :meth:`Link.send` returns.

    The links' send locks are held for the whole batch (taken in one global order),
    so each link's packets go out in sequence-number order, as one :meth:`Link.send`
    at a time would send them; their :class:`SendSequence` locks (taken after them,
    also in one order) from the first packing until the tlog write, so packets of one
    sequence are logged in number order. Every message is packed first; the tlog
    records of the packets that have a peer to go to are written next, with one
    :meth:`~gcs.mavlink.tlog.TlogWriter.write_many` per writer, stamped with the time
    just before the first send; then the packets are written to the transports. So a
    packet is in the log before it is on the wire, and a killed process leaves none
    sent but unlogged (one whose send then fails with an OS error stays logged and is
    counted in ``send_errors``). A message that cannot be encoded is skipped; the
    others are sent, then ``ValueError`` is raised for the first such message.
    """
    links = sorted({id(link): link for link, _ in items}.values(), key=id)
    sequences = sorted({id(link.sequence): link.sequence for link in links}.values(), key=id)
    for link in links:
        link._send_lock.acquire()
    for seq in sequences:
        seq._lock.acquire()
    numbering = True
    try:
        packed: list[tuple[Link, bytes, int] | None] = []
        error: ValueError | None = None
        for link, msg in items:
            target = getattr(msg, "target_system", 0) or 0
            if link._closed:
                packed.append(None)
                continue
            if not link._transport.reachable(target):
                link._n_nopeer += 1
                packed.append(None)
                continue
            try:
                packed.append((link, link._pack(msg), target))
            except ValueError as err:
                error = error or err
                packed.append(None)
        now = unix_now()
        by_log: dict[int, tuple[TlogWriter, list[tuple[bytes, float]]]] = {}
        for p in packed:
            if p is not None and p[0].tlog is not None:
                by_log.setdefault(id(p[0].tlog), (p[0].tlog, []))[1].append((p[1], now))
        for writer, records in by_log.values():
            writer.write_many(records)
        numbering = False
        for seq in sequences:  # logged in order: other senders may number their packets
            seq._lock.release()
        sent = [p is not None and p[0]._transmit(p[1], p[2]) for p in packed]
    finally:
        if numbering:
            for seq in sequences:
                seq._lock.release()
        for link in links:
            link._send_lock.release()
    if error is not None:
        raise error
    return sent


class SendBatch:
    """Messages collected over a command tick and sent as one :func:`send_all` when the
    ``with`` block ends (also when it ends in an exception: the messages already built
    still go out). For one thread; :meth:`add` does not send."""

    def __init__(self) -> None:
        self._items: list[tuple[Link, Any]] = []

    def add(self, link: Link, msg: Any) -> None:
        """Queue ``msg`` for ``link``."""
        self._items.append((link, msg))

    def flush(self) -> list[bool]:
        """Send what was queued (see :func:`send_all`); the batch is empty afterwards."""
        items, self._items = self._items, []
        return send_all(items) if items else []

    def __len__(self) -> int:
        return len(self._items)

    def __enter__(self) -> SendBatch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.flush()


async def open_link(
    url: str, config: LinkConfig | None = None, *, tlog: TlogWriter | None = None, sequence: SendSequence | None = None
) -> Link:
    """Open a link without blocking the loop (TCP connects may take seconds) and start it
    (``sequence``: see :class:`Link`)."""
    link = await asyncio.to_thread(Link, url, config, tlog=tlog, sequence=sequence)
    return link.start()
