"""MAVProxy (the PyPI package, its own interactive shell, scripted over its stdin)
against `gcs mock` over real UDP on 127.0.0.1, as an operator would use it with PX4 or
ArduPilot SITL: `param fetch` completes with the table's count, `param set` / `param
show` round-trip, mode changes by MAVProxy's mode names, `arm throttle`, a takeoff, and
a landing that disarms. Both personalities. Skipped, with the reason, where MAVProxy
cannot be imported (it is in the test extra of pyproject.toml)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mavpeer import free_udp_port

from gcs.mock import spawn_mocks, stop_mocks
from gcs.mock.config import MockConfig
from gcs.mock.params import ParamStore, Settings, table_for

pytest.importorskip("MAVProxy", reason="MAVProxy is not installed (pip install '.[test]')")
pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

SYSID = 1


class MavProxy:
    """mavproxy.py in a subprocess: commands written to its shell's stdin, its output
    read line by line in a thread and searched with :meth:`expect`."""

    def __init__(self, master: str, cwd: Path) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "MAVProxy.mavproxy",
                f"--master={master}",
                "--state-basedir",
                str(cwd),
                "--no-state",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=cwd,
            env=env,
            start_new_session=True,
        )
        self.lines: list[str] = []
        self._seen = 0
        self._cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def send(self, command: str) -> None:
        """Type ``command`` into MAVProxy's shell; what it prints from now on is searched."""
        with self._cond:
            self._seen = len(self.lines)
        assert self.p.stdin is not None
        self.p.stdin.write(command + "\n")
        self.p.stdin.flush()

    def expect(self, pattern: str, timeout: float) -> re.Match[str]:
        """The first match of ``pattern`` in a line printed since the last :meth:`send`,
        waiting at most ``timeout`` s. (MAVProxy prints a mode change when the next
        HEARTBEAT shows it, a STATUSTEXT when it comes: their order on the terminal
        varies, so every expect after a command searches everything printed since.)"""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for i in range(self._seen, len(self.lines)):
                    m = rx.search(self.lines[i])
                    if m:
                        return m
                left = deadline - time.monotonic()
                if left <= 0 or self.p.poll() is not None:
                    tail = "\n".join(self.lines[-30:])
                    raise AssertionError(f"MAVProxy printed no {pattern!r} within {timeout} s; last lines:\n{tail}")
                self._cond.wait(min(left, 0.5))

    def close(self) -> None:
        """Stop MAVProxy: its own ``exit``, then SIGKILL after 1 s (its ``exit`` waits up
        to 10 s on its module threads and it outlives SIGTERM; nothing of its state is kept)."""
        if self.p.poll() is None:
            try:
                self.send("exit")
                self.p.wait(1)
            except (OSError, subprocess.TimeoutExpired):
                self.p.kill()
                self.p.wait(5)


@pytest.fixture
def mavproxy(tmp_path):
    """Start one mock (sysid 1) with extra ``gcs mock`` options and MAVProxy listening
    for it; yields the MavProxy once it has seen the vehicle."""
    started: list = []

    def start(*args: str) -> MavProxy:
        port = free_udp_port()
        mp = MavProxy(f"udpin:127.0.0.1:{port}", tmp_path)
        procs = spawn_mocks(1, port, sysid_base=SYSID, args=list(args))
        started.append((mp, procs))
        mp.expect(rf"Detected vehicle {SYSID}:1", 20.0)
        return mp

    yield start
    for mp, procs in started:
        mp.close()
        assert stop_mocks(procs) == [0]


def _boot_value(autopilot: str, name: str) -> float:
    """What the mock boots ``name`` with (its options drive some, e.g. MPC_TKO_SPEED)."""
    cfg = MockConfig(sysid=SYSID, autopilot=autopilot)
    return ParamStore(table_for(autopilot), Settings.from_config(cfg)).get(name)


def _shows(mp: MavProxy, name: str, timeout: float = 5.0) -> float:
    """The value `param show NAME` prints."""
    mp.send(f"param show {name}")
    return float(mp.expect(rf"^(?:\S+> )*{name}\s+(\S+)", timeout).group(1))


def _set(mp: MavProxy, name: str, value: float) -> None:
    """`param set NAME VALUE`, then `param show` until the vehicle's PARAM_VALUE is in."""
    mp.send(f"param set {name} {value:g}")
    deadline = time.monotonic() + 5.0
    while (got := _shows(mp, name)) != pytest.approx(value):
        assert time.monotonic() < deadline, f"{name} reads {got} after param set {value:g}"
        time.sleep(0.2)


def _fetch_all(mp: MavProxy, autopilot: str) -> None:
    n = len(table_for(autopilot).params)
    t0 = time.monotonic()
    mp.send("param fetch")
    got = int(mp.expect(r"Received (\d+) parameters", 30.0).group(1))
    assert got == n, f"MAVProxy received {got} parameters, the {autopilot} table has {n}"
    assert not [line for line in mp.lines if "FTP" in line and "timed out" in line]  # NAKed at once
    print(f"param fetch ({autopilot}): {n} parameters in {time.monotonic() - t0:.1f} s")


def _relative_alt_m(mp: MavProxy) -> float:
    """GLOBAL_POSITION_INT.relative_alt as MAVProxy shows it (`status`), m."""
    mp.send("status GLOBAL_POSITION_INT")
    return int(mp.expect(r"relative_alt : (-?\d+)", 5.0).group(1)) / 1000.0


def test_mavproxy_flies_the_px4_mock(mavproxy) -> None:
    """PX4 modes by DO_SET_MODE (base mode 29, main mode, sub mode: what pymavlink's
    px4_map holds): MAVProxy 1.8.75's own `mode NAME` cannot command any PX4 vehicle,
    it passes px4_map's tuple to COMMAND_LONG's param1 and fails in struct.pack."""
    mp = mavproxy()
    _fetch_all(mp, "px4")
    assert _shows(mp, "MPC_TKO_SPEED") == pytest.approx(_boot_value("px4", "MPC_TKO_SPEED"))
    _set(mp, "MIS_TAKEOFF_ALT", 1.5)
    _set(mp, "RTL_RETURN_ALT", 2.5)
    mp.send("arm throttle")
    mp.expect(r"\bARMED\b", 5.0)
    mp.send("long DO_SET_MODE 29 4 2")  # AUTO.TAKEOFF to MIS_TAKEOFF_ALT
    mp.expect(r"Mode TAKEOFF", 5.0)
    mp.expect(r"takeoff complete", 10.0)  # the mock's STATUSTEXT
    mp.expect(r"Mode LOITER", 5.0)  # PX4 holds after a takeoff
    assert _relative_alt_m(mp) == pytest.approx(1.5, abs=0.1)
    mp.send("long DO_SET_MODE 29 4 5")  # AUTO.RTL: up to RTL_RETURN_ALT, home, land
    mp.expect(r"Mode RTL", 5.0)
    mp.expect(r"climbing to 2\.5 m above home", 5.0)
    mp.expect(r"return altitude reached", 10.0)
    mp.expect(r"\bDISARMED\b", 20.0)


def test_mavproxy_flies_the_ardupilot_mock(mavproxy) -> None:
    """ArduCopter by MAVProxy's own mode names, `arm throttle` and `takeoff ALT`."""
    mp = mavproxy("--autopilot", "ardupilot")
    _fetch_all(mp, "ardupilot")
    assert _shows(mp, "RTL_ALT") == _boot_value("ardupilot", "RTL_ALT") == 1500
    _set(mp, "RTL_ALT", 250)
    mp.send("mode GUIDED")
    mp.expect(r"Mode GUIDED", 5.0)
    mp.send("arm throttle")
    mp.expect(r"\bARMED\b", 5.0)
    mp.send("takeoff 1.5")
    mp.expect(r"takeoff complete", 10.0)
    assert _relative_alt_m(mp) == pytest.approx(1.5, abs=0.1)
    mp.send("mode BRAKE")
    mp.expect(r"Mode BRAKE", 5.0)
    mp.send("mode RTL")
    mp.expect(r"Mode RTL", 5.0)
    mp.expect(r"climbing to 2\.5 m above home", 5.0)  # RTL_ALT 250 cm
    mp.expect(r"return altitude reached", 10.0)
    mp.expect(r"\bDISARMED\b", 25.0)
