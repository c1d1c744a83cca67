"""MAVLink telemetry logs (.tlog), written durably and read back (docs/method.md §8).

Format: a plain concatenation of records, each an 8-byte big-endian unsigned time in
microseconds since the Unix epoch (``usec & ~3``, the two low bits are the link id in
pymavlink's reader, here always 0) followed by one complete MAVLink packet exactly as
it went over the wire (``msg.get_msgbuf()``). pymavlink's ``mavutil.mavlink_connection``
and ``mavlogdump.py`` read it; the record time becomes ``msg._timestamp``.

Durability: the file is opened with ``O_APPEND`` and every record (header and packet)
goes to the kernel in ONE ``os.write`` call (:meth:`TlogWriter.write_many`: several
whole records in one call, as the links write a command tick's packets before sending
them and a read's packets before delivering them). A process killed with SIGKILL therefore
leaves a file that ends on a record boundary with every record handed to
:meth:`TlogWriter.write` before the kill (the page cache survives the process; only a
power loss needs :meth:`TlogWriter.sync`). A short write (disk full in the middle of
a record) is cut back with ``ftruncate`` so that no partial record stays in the file.

Failures never propagate into the flight loop: a failing write is counted, warned
about once per outage (logger ``gcs.mavlink.tlog``), and the writer keeps trying with
the next record, so logging resumes by itself when space comes back (disk full:
``ENOSPC``; file-size limit: ``EFBIG``). The state is explicit in :attr:`TlogWriter.stats`:
``failing`` (the last write failed), ``outages`` (how many times writing went from
working to failing) and ``errors`` (records lost); the station polls it to tell the
operator when the log degrades and when it resumes. Records written before an outage
stay intact: a record is either wholly in the file or not at all.
"""

from __future__ import annotations

import errno
import logging
import os
import struct
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .clock import unix_now
from .dialect import mavutil

__all__ = ["TlogStats", "TlogWriter", "encode_record", "read_tlog"]

log = logging.getLogger(__name__)

_HEADER = struct.Struct(">Q")


def encode_record(packet: bytes | bytearray, timestamp: float) -> bytes:
    """One tlog record: 8-byte big-endian ``usec & ~3`` then the packet bytes.

    ``timestamp`` is in seconds since the Unix epoch (:func:`gcs.mavlink.clock.unix_now`).
    """
    usec = int(timestamp * 1e6) & ~3
    return _HEADER.pack(usec) + bytes(packet)


def _whole_records(chunks: list[bytes], n: int) -> tuple[int, int]:
    """How many of ``chunks`` (and their bytes) lie wholly within the first ``n`` bytes."""
    kept = size = 0
    for c in chunks:
        if size + len(c) > n:
            break
        kept += 1
        size += len(c)
    return kept, size


@dataclass(frozen=True)
class TlogStats:
    """Counters of one writer (a snapshot)."""

    records: int
    """Records completely written."""
    bytes: int
    """Bytes of complete records written."""
    errors: int
    """Records lost to a failed or short write."""
    last_error: str | None
    """Text of the most recent write error, or None."""
    failing: bool = False
    """The most recent write failed (the log is degraded now)."""
    outages: int = 0
    """Times writing went from working (or not started) to failing."""
    resumed: int = 0
    """Times writing came back after an outage (at a size limit or a nearly full disk a
    small record may still fit between failing ones: count flaps, not recoveries)."""
    streak: int = 0
    """Records written in a row since the last failure (or since the start)."""


class TlogWriter:
    """Append-only, thread-safe, per-record durable tlog writer.

    ``write`` may be called from any thread (the link reader threads and the event
    loop both do). It never raises on I/O errors; see the module docstring.
    """

    def __init__(self, path: str | os.PathLike[str], *, truncate: bool = False, exclusive: bool = False) -> None:
        """Open (create) ``path`` for appending; ``truncate`` empties an existing file;
        ``exclusive`` refuses an existing file (``FileExistsError``: a flight never
        appends to another flight's log, even if two start at once).

        Raises ``OSError`` only here, at open time (wrong directory, no permission), so
        that a mission does not start without its log.
        """
        self.path = Path(path)
        """Where the log goes."""
        flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC
        if truncate:
            flags |= os.O_TRUNC
        if exclusive:
            flags |= os.O_EXCL
        self._fd: int | None = os.open(self.path, flags, 0o644)
        try:
            self._size = os.fstat(self._fd).st_size
        except OSError:
            self._size = 0
        self._lock = threading.Lock()
        self._records = 0
        self._bytes = 0
        self._errors = 0
        self._last_error: str | None = None
        self._failing = False
        self._outages = 0
        self._resumed = 0
        self._streak = 0

    # -- writing -----------------------------------------------------------------
    def write(self, packet: bytes | bytearray, timestamp: float | None = None) -> bool:
        """Append one packet stamped with ``timestamp`` (s since epoch; default now).

        Returns True if the whole record reached the kernel, False if it was lost
        (closed writer or I/O error, counted in :attr:`stats`).
        """
        return self.write_many(((packet, unix_now() if timestamp is None else timestamp),)) == 1

    def write_many(self, records: Sequence[tuple[bytes | bytearray, float]]) -> int:
        """Append several ``(packet, timestamp s since epoch)`` records with ONE
        ``os.write`` (a command tick's packets, a read's batch). Returns how many
        records reached the kernel.

        Each record is still whole in the file or not at all: after a short write the
        records that fit completely stay, the partial one is cut back, it and the rest
        are counted lost.
        """
        if not records:
            return 0
        chunks = [encode_record(p, t) for p, t in records]
        data = chunks[0] if len(chunks) == 1 else b"".join(chunks)
        with self._lock:
            fd = self._fd
            if fd is None:
                return 0
            try:
                n = os.write(fd, data)
            except OSError as err:
                self._failed(f"{err.strerror or err} (errno {err.errno})", len(chunks))
                return 0
            kept, kept_bytes = len(chunks), n
            if n != len(data):
                kept, kept_bytes = _whole_records(chunks, n)
                self._size += kept_bytes
                self._cut_back(fd)
            else:
                self._size += n
            if kept:
                self._records += kept
                self._bytes += kept_bytes
                self._streak += kept
                if self._failing:
                    self._failing = False
                    self._resumed += 1
                    log.warning("tlog %s: writing again after %d lost records", self.path, self._errors)
            if kept < len(chunks):
                self._failed(f"short write {n} of {len(data)} bytes", len(chunks) - kept)
            return kept

    def write_message(self, msg: Any, timestamp: float | None = None) -> bool:
        """Append a pymavlink message that has been packed or received (its msgbuf)."""
        buf = msg.get_msgbuf()
        if not buf:
            return False
        return self.write(buf, timestamp)

    def _cut_back(self, fd: int) -> None:
        try:
            os.ftruncate(fd, self._size)
        except OSError as err:  # e.g. a character device such as /dev/full
            if err.errno not in (errno.EINVAL, errno.ESPIPE, errno.EBADF):
                self._last_error = f"ftruncate after short write failed: {err.strerror}"

    def _failed(self, text: str, lost: int = 1) -> None:
        self._errors += lost
        self._last_error = text
        self._streak = 0
        if not self._failing:
            self._failing = True
            self._outages += 1
            log.warning("tlog %s: write failed (%s); counting lost records and continuing", self.path, text)

    # -- housekeeping ------------------------------------------------------------
    @property
    def stats(self) -> TlogStats:
        """Counters so far."""
        with self._lock:
            return TlogStats(
                self._records,
                self._bytes,
                self._errors,
                self._last_error,
                self._failing,
                self._outages,
                self._resumed,
                self._streak,
            )

    def sync(self) -> None:
        """fsync the file (protects against power loss; slow, keep out of the flight loop)."""
        with self._lock:
            if self._fd is not None:
                try:
                    os.fsync(self._fd)
                except OSError as err:
                    self._failed(f"fsync: {err.strerror}")

    def close(self) -> None:
        """Close the file; later writes return False. Idempotent."""
        with self._lock:
            fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._fd is None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_tlog(path: str | os.PathLike[str], *, include_bad: bool = False) -> Iterator[tuple[float, Any]]:
    """Yield ``(timestamp, msg)`` for every record of a tlog, read with pymavlink.

    ``timestamp`` is the record time in seconds since the epoch (pymavlink's
    ``msg._timestamp``). BAD_DATA pseudo-messages (corrupt records) are skipped unless
    ``include_bad``.
    """
    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    try:
        while True:
            msg = conn.recv_msg()
            if msg is None:
                return
            if msg.get_type() == "BAD_DATA" and not include_bad:
                continue
            yield float(msg._timestamp), msg
    finally:
        conn.close()
