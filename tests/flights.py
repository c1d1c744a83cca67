"""Helpers for end-to-end flight tests: missions written to disk, the real `gcs`
command in a subprocess, and waiting for what it prints."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import yaml

from gcs.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
WAYPOINTS = ROOT / "missions" / "waypoints.yaml"


def write_mission(tmp: Path, updates: dict, name: str = "mission.yaml", base: Path = WAYPOINTS) -> Path:
    """A mission file derived from ``base`` with nested ``updates``; returns its path."""
    m = load_mission(base).with_updates(updates)
    path = tmp / name
    path.write_text(yaml.safe_dump(m.spec.model_dump(mode="json"), sort_keys=False))
    return path


def short_mission(tmp: Path, **extra: dict) -> Path:
    """waypoints.yaml on a 3 m straight leg (12 s) with a 1 s hold: a ~25 s dry run."""
    upd = {
        "path": {"waypoints": [[0.0, 0.0, 1.8], [3.0, 0.0, 1.8]], "hold_s": 1.0},
        # CI shares 2 cores between two flights and their ten mocks: a 1.5 s link timeout
        # is a real vehicle's figure, 3 s keeps a loaded machine from tripping it
        "failsafe": {"link_timeout_s": 3.0},
    }
    for k, v in extra.items():
        upd[k] = v
    return write_mission(tmp, upd, "short.yaml")


def gcs_cmd(*args: str) -> list[str]:
    """The command line of `python -m gcs ARGS`."""
    return [sys.executable, "-m", "gcs", *args]


def start_gcs(*args: str, cwd: Path) -> subprocess.Popen:
    """Start `gcs ARGS` with line-buffered text output."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        gcs_cmd(*args),
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,
    )


def wait_for_line(p: subprocess.Popen, needle: str, timeout: float) -> list[str]:
    """Read p's output until a line contains ``needle``; return the lines read."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        r, _, _ = select.select([p.stdout], [], [], 0.5)
        if r:
            line = p.stdout.readline()
            if line == "":
                break
            lines.append(line)
            if needle in line:
                return lines
        elif p.poll() is not None:
            break
    raise AssertionError(f"no line with {needle!r} within {timeout} s; output:\n{''.join(lines[-40:])}")


def finish(p: subprocess.Popen, timeout: float) -> tuple[int, str]:
    """Wait for p to exit; return its code and the rest of its output."""
    out, _ = p.communicate(timeout=timeout)
    return p.returncode, out


def fly_on_mocks(
    tmp: Path, base: Path, name: str, updates: dict, mock_fields: dict, timeout: float = 240, args: tuple[str, ...] = ()
) -> dict:
    """Start mocks for mission file ``base`` with ``mock_fields`` overriding their
    configuration (what the vehicles really are), fly them with `gcs fly` on ``base``
    plus ``updates`` (what the station believes) and the options ``args``, and return the
    flight's summary; the flight must exit 0."""
    from gcs.station.dryrun import mock_vehicles, start_dry_run

    m = load_mission(base)
    mocks = start_dry_run(m, extra=mock_fields)
    try:
        mission = write_mission(
            tmp, {"vehicles": mock_vehicles(m, mocks.connections), **updates}, f"{name}.yaml", base=base
        )
        out = tmp / f"flight-{name}"
        p = start_gcs("fly", str(mission), "--out", str(out), *args, cwd=tmp)
        try:
            code, text = finish(p, timeout)
        finally:
            p.kill()
    finally:
        mocks.stop()
    assert code == 0, text[-2000:]
    return summary(out)


def summary(out_dir: Path) -> dict:
    """The flight's summary.json."""
    return json.loads((out_dir / "summary.json").read_text())
