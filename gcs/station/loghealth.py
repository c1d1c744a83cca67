"""The health of the flight's .tlog while it flies: degraded when writes fail, resumed
when they succeed again, and the status line's standing warning."""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass

from ..mavlink.tlog import TlogWriter
from .journal import FlightJournal

log = logging.getLogger("gcs.station")


@dataclass(frozen=True)
class TlogReport:
    """The .tlog's health at the end of the flight, as summary.json's ``tlog_status``."""

    records: int
    """Records written (all intact)."""
    bytes: int
    """Bytes written."""
    lost_records: int
    """Records that could not be written."""
    outages: int
    """``log-degraded`` events."""
    resumed: int
    """``log-resumed`` events."""
    degraded_at_end: bool
    """Still failing when the flight ended."""
    last_error: str | None
    """The last write error."""


class LogHealth:
    """Watches a flight's :class:`TlogWriter` and reports changes as journal events."""

    WATCH_S = 0.25
    """How often :meth:`watch` checks that the .tlog is being written, s."""

    RESUMED_AFTER = 50
    """Records written in a row before a degraded .tlog counts as resumed (near a size
    limit or a full disk a small record can fit between failing ones)."""

    def __init__(self, tlog: TlogWriter, journal: FlightJournal) -> None:
        self.tlog = tlog
        self._journal = journal
        self.degraded = False
        """The .tlog is failing (reported by a ``log-degraded`` event, not yet resumed)."""
        self.outages = 0
        """``log-degraded`` events."""
        self.resumes = 0
        """``log-resumed`` events."""
        self._errors_seen = 0

    def check(self) -> None:
        """Report a change of the .tlog's health: ``log-degraded`` when writes start
        failing (disk full, file-size limit, I/O error; the flight goes on, the records
        in the file stay intact), ``log-resumed`` once :attr:`RESUMED_AFTER` records
        in a row were written again."""
        w = self.tlog
        st = w.stats
        if not self.degraded and st.errors > self._errors_seen:
            self.degraded = True
            self.outages += 1
            self._journal.event(
                "log-degraded",
                f"{w.path.name} cannot be written ({st.last_error}); "
                f"{st.records} records kept, {st.errors} lost so far; flying on, "
                "the log resumes by itself if writes succeed again",
            )
        elif self.degraded and not st.failing and st.streak >= self.RESUMED_AFTER:
            self.degraded = False
            self.resumes += 1
            self._journal.event(
                "log-resumed", f"{w.path.name} is written again ({st.errors} records lost in all, {st.records} written)"
            )
        self._errors_seen = st.errors

    async def watch(self) -> None:
        """:meth:`check` every :attr:`WATCH_S` until cancelled; a failing check is logged."""
        while True:
            await asyncio.sleep(self.WATCH_S)
            try:
                self.check()
            except Exception:  # reporting must never take the flight down
                log.exception("log check failed")

    def warnings(self) -> list[str]:
        """Standing warnings for the status line."""
        st = self.tlog.stats
        if self.degraded:
            return [f"LOG DEGRADED: {st.errors} records lost ({st.last_error})"]
        if st.errors:
            return [f"log resumed; {st.errors} records lost"]
        return []

    def report(self) -> TlogReport:
        """The health now, for the summary."""
        st = self.tlog.stats
        return TlogReport(st.records, st.bytes, st.errors, self.outages, self.resumes, self.degraded, st.last_error)
