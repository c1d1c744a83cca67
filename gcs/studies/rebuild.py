"""``gcs results``: the results page from the cache, running only the studies whose
cached JSON is stale (:func:`gcs.studies.files.cached_table`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..mission import Mission
from .files import cached_table, source_fingerprint, study_fingerprint, write_study
from .paper import Mapper


@dataclass
class PageBuild:
    """What :func:`build_results_page` did."""

    out: Path
    """The page written."""
    runs: dict[str, dict[str, Any]]
    """Per study: its run record, ``source`` "run" or "cache"."""
    elapsed_s: float
    """Wall time of running the stale studies, s."""

    def count(self, source: str) -> int:
        """How many studies came from ``source`` ("run" or "cache")."""
        return sum(v["source"] == source for v in self.runs.values())


def build_results_page(
    mission: Mission,
    out: Path,
    cache: Path,
    mapper: Mapper,
    *,
    fresh: bool = False,
    workers: int | None = None,
    log: Callable[[str], None] = lambda _: None,
) -> PageBuild:
    """Write the results page ``out`` (and its PNGs under ``img/`` beside it) for
    ``mission``: each study of :func:`gcs.studies.results_page.page_studies` comes from
    ``cache/study-<name>/<name>.json`` when that is fresh (and ``fresh`` is False), else
    it is run through ``mapper`` and written there. ``workers`` is recorded in the run
    record (None: the default pool size); ``log`` gets one line before the runs start."""
    from .paper import plan_times, run_studies, unprotected_open_loop
    from .results_page import page_studies, write_page
    from .sweep import default_workers

    src = source_fingerprint()
    all_studies = page_studies(mission)
    tables: dict[str, Any] = {}
    runs: dict[str, dict[str, Any]] = {}
    todo = []
    for s in all_studies:
        fp = study_fingerprint(s, src)
        hit = None if fresh else cached_table(cache / f"study-{s.name}" / f"{s.name}.json", fp)
        if hit is not None:
            tables[s.name] = hit[0]
            runs[s.name] = dict(hit[1], source="cache")
            continue
        todo.append((s, fp))
    t0 = time.perf_counter()
    cpu0 = _cpu_seconds()
    if todo:
        log(f"running {', '.join(s.name for s, _ in todo)} ({sum(len(s.points) for s, _ in todo)} plans)")
        done = run_studies([s for s, _ in todo], mapper)
        info = {
            "wall_s": time.perf_counter() - t0,
            "cpu_s": _cpu_seconds() - cpu0,
            "date": time.strftime("%Y-%m-%d %H:%M"),
            "workers": workers or default_workers(),
            "studies": [s.name for s, _ in todo],
        }
        for (s, fp), table in zip(todo, done, strict=True):
            write_study(table, mission, cache / f"study-{s.name}", {"fingerprint": fp, "run": info})
            tables[s.name] = table
            runs[s.name] = dict(info, source="run")
    elapsed = time.perf_counter() - t0
    extras = {"unprotected": unprotected_open_loop(mission), "plan_times_s": plan_times(mission)}
    sitl = out.parent / "sitl-flights.json"  # written by tools/sitl_flights.py
    if sitl.is_file():
        extras["sitl_flights"] = json.loads(sitl.read_text())
    write_page([tables[s.name] for s in all_studies], mission, out, runs=runs, extras=extras)
    return PageBuild(out=out, runs=runs, elapsed_s=elapsed)


def _cpu_seconds() -> float:
    """CPU time (user + system, s) of this process and of its finished children (the pool's workers)."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime
