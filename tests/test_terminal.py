"""The station's terminal output: one live table redrawn in place on a TTY (a real
pty), events once as single lines above it, plain periodic lines otherwise, and the
flight clock counting through takeoff and hand-over."""

from __future__ import annotations

import io
import json
import os
import pty
import re
import select
import subprocess
import sys
import time
from collections import Counter

import pytest
from flights import short_mission

from gcs.station.status import Clock, StatusBoard, VehicleLine

ERASE = re.compile(r"\x1b\[(\d+)F\x1b\[J")


def screen(text: str) -> list[str]:
    """The screen a terminal shows after ``text``: lines, with ``ESC[nF`` (cursor up n
    lines, to column 0) and ``ESC[J`` (clear to the end) applied; other escapes fail."""
    lines: list[str] = [""]
    row = 0
    i = 0
    while i < len(text):
        m = re.compile(r"\x1b\[(\d*)([A-Za-z])").match(text, i)
        if m:
            n, code = int(m.group(1) or 1), m.group(2)
            if code == "F":
                row = max(0, row - n)
            elif code == "J":
                del lines[row + 1 :]
                lines[row] = ""
            else:
                raise AssertionError(f"unexpected escape {m.group(0)!r}")
            i = m.end()
            continue
        c = text[i]
        if c == "\n":
            row += 1
            if row == len(lines):
                lines.append("")
        elif c != "\r":
            lines[row] += c
        i += 1
    return lines[:-1] if lines and lines[-1] == "" else lines


def _lines(n: int = 3) -> list[VehicleLine]:
    return [
        VehicleLine(f"drone {i + 1} (sysid {i + 1})", "OFFBOARD", True, 50.0, 0.0, 0.01 * i, False) for i in range(n)
    ]


def test_tty_table_redraws_in_place_and_keeps_messages_above():
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "w", closefd=True) as tty:
            board = StatusBoard(tty)
            assert board.tty
            board.show("takeoff", Clock(1.0), None, _lines(), 0.0)
            board.show("takeoff", Clock(1.5), None, _lines(), 0.5)
            board.message("gcs: handover: formation controller in command")
            board.show("mission", Clock(2.0, 0.1, 41.1), 0.002, _lines(), 1.0)
        out = b""
        while select.select([master], [], [], 0.2)[0]:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
    finally:
        os.close(master)
    text = out.decode()
    assert len(ERASE.findall(text)) == 3 and all(int(n) == 5 for n in ERASE.findall(text))  # head, header, 3 rows
    shown = screen(text)
    assert shown[0] == "gcs: handover: formation controller in command"
    assert shown[1].startswith("[mission] T+   2.0 s  mission   0.1 / 41.1 s   team TATD 2.00 mm")
    assert len(shown) == 1 + 5 and "vehicle" in shown[2] and shown[3].lstrip().startswith("drone 1")


def test_plain_lines_every_period_and_messages_once():
    buf = io.StringIO()
    board = StatusBoard(buf, plain_every_s=5.0)
    assert not board.tty
    for k in range(11):
        board.show("takeoff", Clock(k * 1.0), None, _lines(), float(k))
        if k == 3:
            board.message("gcs: plan: solved")
    out = buf.getvalue().splitlines()
    assert "\x1b" not in buf.getvalue()
    assert [ln.split("]")[0] for ln in out] == ["[takeoff", "gcs: plan: solved", "[takeoff", "[takeoff"]
    assert "T+   0.0 s" in out[0] and "T+   5.0 s" in out[2] and "T+  10.0 s" in out[3]
    assert "mission     -  s" in out[0]  # no mission time before the mission, labelled


def _read_pty(master: int, proc: subprocess.Popen, timeout: float) -> str:
    out = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        r, _, _ = select.select([master], [], [], 0.5)
        if r:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    return out.decode("utf-8", "replace")


@pytest.mark.slow
@pytest.mark.xdist_group("flights-1")
def test_dry_run_on_a_terminal(tmp_path):
    """`gcs fly --dry-run` on a pty: the table is redrawn in place (the final screen has
    exactly one), each event is printed once, the mocks' logs are not on the terminal,
    and the flight clock counts through takeoff and hand-over."""
    mission = short_mission(tmp_path)
    out = tmp_path / "flight"
    master, slave = pty.openpty()
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200", LINES="50")
    p = subprocess.Popen(
        [sys.executable, "-m", "gcs", "fly", str(mission), "--dry-run", "--out", str(out)],
        cwd=tmp_path,
        stdin=slave,
        stdout=slave,
        stderr=slave,
        env=env,
        start_new_session=True,
    )
    os.close(slave)
    try:
        text = _read_pty(master, p, 240)
        code = p.wait(60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
        os.close(master)
    assert code == 0, text[-3000:]
    text = text.replace("\r\n", "\n")
    erases = ERASE.findall(text)
    assert len(erases) > 20 and set(erases) == {"7"}, set(erases)  # head + header + 5 rows, redrawn
    for kind in ("plan", "handover", "landed"):
        assert len(re.findall(rf"gcs: {kind}: ", text)) == 1, kind
    assert "WARNING" not in text and "gcs.mock" not in text and "Traceback" not in text
    final = screen(text)
    assert sum(ln.startswith("  vehicle ") for ln in final) == 1, "\n".join(final)
    assert any("flight completed" in ln for ln in final)
    # the flight clock counts in every phase; the mission time only from the hand-over
    heads = re.findall(r"\[(\w+)\] T\+ *([\d.]+) s  mission +([\d.]+|-)", text)
    takeoff = [float(t) for ph, t, _ in heads if ph == "takeoff"]
    assert len(takeoff) >= 3 and takeoff == sorted(takeoff) and takeoff[-1] > takeoff[0] + 0.5
    assert all(m == "-" for ph, _, m in heads if ph == "takeoff")
    mission_t = [float(m) for ph, _, m in heads if ph == "mission" and m != "-"]
    assert mission_t and mission_t == sorted(mission_t) and mission_t[-1] > 5.0
    assert (out / "mocks.log").stat().st_size > 0  # where the mocks' logs went


@pytest.mark.slow
@pytest.mark.xdist_group("flights-1")
def test_dry_run_through_a_pipe(tmp_path):
    """stdout a pipe: plain periodic lines (no escapes), every event printed once, none
    twice through the log, and the flight clock counting before the mission starts."""
    mission = short_mission(tmp_path)
    out = tmp_path / "flight"
    p = subprocess.run(
        [sys.executable, "-m", "gcs", "fly", str(mission), "--dry-run", "--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=240,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    text = p.stdout
    assert "\x1b" not in text and "gcs.station" not in p.stderr  # events not again through the logger
    events = json.loads((out / "summary.json").read_text())["events"]
    for line, n in Counter(f"gcs: {e['kind']}: {e['detail']}\n" for e in events).items():
        assert text.count(line) == n, (line, n)
    heads = re.findall(r"^\[(\w+)\] T\+ *([\d.]+) s  mission +([\d.]+|-)", text, re.M)
    flight = [float(t) for _, t, _ in heads]
    assert len(heads) >= 5 and flight == sorted(flight)
    before = [float(t) for ph, t, m in heads if m == "-"]
    assert before and before[-1] > 0.5  # the clock counts before the first mission tick
    gaps = [b - a for a, b in zip(flight, flight[1:], strict=False)]
    assert min(gaps) > 4.0  # one plain line every 5 s, not one per refresh
