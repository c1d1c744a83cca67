"""A mock vehicle process loads only what it flies with.

Every dry-run vehicle is its own ``python -m gcs.cli.mock`` process, so each module it
imports is paid once per vehicle per flight (scipy alone was ~0.3 s CPU of a ~0.6 s
start). These tests start real mock processes and read what they loaded.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gcs.mock.config import MockConfig
from gcs.mock.spawn import spawn_configs, stop_mocks

ROOT = Path(__file__).resolve().parents[1]

NOT_IN_A_MOCK = (
    "scipy",
    "pydantic",
    "pydantic_core",
    "matplotlib",
    "numba",
    "llvmlite",
    "yaml",
    "asyncio",
    "aiohttp",
    "pymavlink.mavutil",
    "gcs.mission",
    "gcs.mavlink.link",
    "gcs.mavlink.commands",
    "gcs.station",
)
"""Modules a mock vehicle must not import: the station's, the solvers', the schema's."""


def test_mock_imports_leave_out_the_station_and_the_solvers():
    """What ``gcs mock`` imports to run one vehicle (the command, the server, a built
    vehicle with its parameters and telemetry) leaves the heavy packages out."""
    code = (
        "import sys\n"
        "from gcs.cli.mock import mock\n"
        "from gcs.connections import connection_problem\n"
        "from gcs.mock.config import MockConfig\n"
        "from gcs.mock.server import MockVehicle\n"
        "v = MockVehicle(MockConfig(sysid=3, connection='udpout:127.0.0.1:9'))\n"
        "v.telemetry.due(v.autopilot.now + 1.0)\n"
        "v.sock.close()\n"
        f"bad = [m for m in {NOT_IN_A_MOCK!r} if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"a mock process imports {out.stdout.strip()}"


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="reads /proc/PID/maps (Linux)")
def test_running_mock_process_maps_no_scipy_or_pydantic():
    """A real mock process, started as the dry run starts them, has none of the heavy
    packages' compiled extensions mapped (a lazy import that crept back shows here)."""
    procs = spawn_configs([MockConfig(sysid=7, connection="udpout:127.0.0.1:9")])
    try:
        maps = Path(f"/proc/{procs[0].pid}/maps").read_text()
    finally:
        stop_mocks(procs)
    assert "numpy" in maps  # the check sees the site-packages extensions at all
    loaded = sorted(
        {
            pkg
            for pkg in ("scipy", "pydantic_core", "matplotlib", "numba", "llvmlite", "yaml")
            if f"/{pkg}/" in maps or f"/_{pkg}" in maps
        }
    )
    assert loaded == []
