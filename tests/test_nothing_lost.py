"""Nothing lost (issue 6, item 5) at station level: the flight's summary is written
atomically, and a flight whose .tlog cannot be written (a file-size limit: ``write``
fails with EFBIG, as it fails with ENOSPC on a full disk) warns, keeps flying, lands,
resumes logging when writes succeed again, and leaves an intact log and a complete
summary.

Real parts only: the writers run in child processes under a real RLIMIT_FSIZE (with
SIGXFSZ ignored, so the kernel returns EFBIG instead of killing the process); the
flight is a real ``gcs fly --dry-run`` (five mock processes, real UDP) whose limit the
test raises from outside with ``prlimit(2)`` to make space "come back".
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from flights import ROOT, finish, short_mission, wait_for_line

from gcs.mavlink.tlog import read_tlog
from gcs.replay.framing import scan_tlog


def _child_env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _strict_json(path: Path) -> dict:
    """Parse as strict JSON: NaN / Infinity are not JSON and fail here."""

    def bad(c: str) -> None:
        raise ValueError(f"{path}: non-JSON constant {c}")

    return json.loads(path.read_text(), parse_constant=bad)


ATOMIC = textwrap.dedent(
    """
    import errno, resource, signal, sys
    from pathlib import Path
    from gcs.fileio import write_atomic
    from gcs.station.summary import summary_bytes
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    path = Path(sys.argv[1])
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, resource.RLIM_INFINITY))
    try:
        write_atomic(path, summary_bytes({"outcome": "new", "pad": "x" * 10000}))
        print("written")
    except OSError as err:
        print("failed", errno.errorcode[err.errno])
    try:  # the same without fsync (the mock's parameter file)
        write_atomic(path, "y" * 10000, durable=False)
        print("written")
    except OSError as err:
        print("failed", errno.errorcode[err.errno])
    write_atomic(path.with_name("small.json"), summary_bytes({"tatd": float("nan"), "n": 3}))
    """
)


def test_summary_write_is_atomic_under_a_size_limit(tmp_path):
    """A summary that does not fit leaves the previous summary.json whole and no
    temporary file; one that fits is complete, and strict JSON (NaN becomes null)."""
    old = tmp_path / "summary.json"
    old.write_text(json.dumps({"outcome": "old"}))
    script = tmp_path / "atomic.py"
    script.write_text(ATOMIC)
    out = subprocess.run(
        [sys.executable, str(script), str(old)],
        capture_output=True,
        text=True,
        env=_child_env(),
        timeout=60,
        check=True,
    ).stdout.split()
    assert out == ["failed", "EFBIG", "failed", "EFBIG"]
    assert _strict_json(old) == {"outcome": "old"}
    assert _strict_json(tmp_path / "small.json") == {"n": 3, "tatd": None}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["atomic.py", "small.json", "summary.json"]


RESUME = textwrap.dedent(
    """
    import json, resource, signal, sys
    from gcs.mavlink.link import mavlink
    from gcs.mavlink.tlog import TlogWriter
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, resource.RLIM_INFINITY))
    w = TlogWriter(sys.argv[1], truncate=True)
    mav = mavlink.MAVLink(None, 1, 1)
    ok = []
    for i in range(100):
        if i == 60:  # space comes back
            resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
        m = mav.system_time_encode(1, 0x80000000 | i)
        if w.write(m.pack(mav), 1765000000.0 + i):
            ok.append(i)
        mav.seq = (mav.seq + 1) % 256
        if i == 59:
            failing = w.stats.failing
    st = w.stats
    print(json.dumps({"ok": ok, "failing_before": failing, "failing": st.failing, "outages": st.outages,
                      "resumed": st.resumed, "errors": st.errors, "records": st.records}))
    """
)


def test_tlog_degrades_and_resumes_when_space_comes_back(tmp_path):
    path = tmp_path / "r.tlog"
    script = tmp_path / "resume.py"
    script.write_text(RESUME)
    out = subprocess.run(
        [sys.executable, str(script), str(path)],
        capture_output=True,
        text=True,
        env=_child_env(),
        timeout=60,
        check=True,
    )
    r = json.loads(out.stdout)
    n_fit = 1000 // 32  # 32-byte records (8 + 12 framing + 12 payload)
    assert r["ok"] == list(range(n_fit)) + list(range(60, 100))
    assert r["failing_before"] and not r["failing"]
    assert (r["outages"], r["resumed"], r["errors"], r["records"]) == (1, 1, 60 - n_fit, n_fit + 40)
    assert [m.time_boot_ms & 0xFFFF for _, m in read_tlog(path)] == r["ok"]
    assert "writing again" in out.stderr


def _limit_fsize(soft: int):
    def pre() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, resource.RLIM_INFINITY))

    return pre


FIRST_LIMIT = 500_000
"""Bytes of .tlog before writes fail: a short dry run logs ~50 kB/s, ~300 kB by the
hand-over (about 7 s in) and ~1.2 MB in all, so this is about 3 s into the formation flight."""
SECOND_LIMIT = 900_000
"""After the test raises the limit: logging resumes, then fails again ~8 s later, still in
the formation flight, and stays degraded to the end (the summary and npz still fit: the
limit is per file)."""


@pytest.mark.slow
@pytest.mark.xdist_group("flights-2")
def test_flight_flies_on_when_its_log_cannot_be_written(tmp_path):
    """The station warns (event + status line), keeps flying and lands; the log resumes
    when writes succeed again and degrades again, explicitly; the .tlog holds only whole
    records, every one the writer counted; summary.json is complete strict JSON that
    says what was lost."""
    mission = short_mission(tmp_path)
    out = tmp_path / "flight"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen(
        [sys.executable, "-m", "gcs", "fly", str(mission), "--dry-run", "--out", str(out)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,
        preexec_fn=_limit_fsize(FIRST_LIMIT),
    )
    lines: list[str] = []
    try:
        lines += wait_for_line(p, "gcs: log-degraded:", 120)
        assert any("formation controller in command" in ln for ln in lines), "".join(lines[-30:])
        resource.prlimit(p.pid, resource.RLIMIT_FSIZE, (SECOND_LIMIT, resource.RLIM_INFINITY))
        lines += wait_for_line(p, "gcs: log-resumed:", 30)
        lines += wait_for_line(p, "gcs: log-degraded:", 60)
        code, rest = finish(p, 120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(30)
    text = "".join(lines) + rest
    assert code == 0, text[-3000:]
    assert "flight completed" in text and "Traceback" not in text
    assert "gcs: landed: every vehicle landed and disarmed" in text
    assert "!! LOG DEGRADED" in text  # the standing warning on the status line
    assert "lost" in text.split("gcs: warning:", 1)[1].splitlines()[0]

    s = _strict_json(out / "summary.json")
    assert s["outcome"] == "completed" and s["figures"]["tatd_3d_m"] is not None
    kinds = [e["kind"] for e in s["events"]]
    assert kinds.count("log-degraded") == 2 and kinds.count("log-resumed") == 1
    assert "landed" in kinds and "failsafe" not in kinds
    ts = s["tlog_status"]
    assert (ts["outages"], ts["resumed"], ts["degraded_at_end"]) == (2, 1, True)
    # EFBIG, or a short write cut back when a record straddles the limit
    assert ts["lost_records"] > 1000 and ("errno 27" in ts["last_error"] or "short write" in ts["last_error"])
    assert s["files"] == {"flight.npz": "written", "summary.json": "written"}
    assert s["signing"] == {"enabled": False}

    tlog = out / "flight.tlog"
    size = tlog.stat().st_size
    assert size == ts["bytes"] <= SECOND_LIMIT
    scan = scan_tlog(tlog)
    assert not scan.skipped and len(scan.offsets) == ts["records"]
    recs = list(read_tlog(tlog, include_bad=True))
    assert len(recs) == ts["records"] and all(m.get_type() != "BAD_DATA" for _, m in recs)
    assert sum(8 + len(m.get_msgbuf()) for _, m in recs) == size
    # the log covers the flight from before the hand-over to the second outage, which
    # lasted to the end: no record from the landing
    times = [t for t, _ in recs]
    start = s["mission_start_unix"]
    landed = start + next(e["t_s"] for e in s["events"] if e["kind"] == "landed")
    assert times[0] < start < times[-1] < landed - 1.0
    n_sat = sum(1 for _, m in recs if m.get_type() == "SET_ATTITUDE_TARGET")
    assert n_sat > 500
