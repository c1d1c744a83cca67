"""The built-in mock vehicle (profile "mock" of docs/method.md §7): a real MAVLink 2 endpoint on UDP
that flies the linear model of docs/method.md §2 and behaves like PX4 (or, on request, ArduPilot).

Modules, one job each:

* :mod:`gcs.mock.config`: :class:`MockConfig`, every setting of one vehicle, with its
  option, range and help (read by ``gcs mock``) and its JSON form (sent to a mock process);
* :mod:`gcs.mock.settings`: the machinery of that (settings in field metadata, the
  strict JSON codec);
* :mod:`gcs.mock.plant`: the physics (exact ZOH discretization, ground contact, gusts);
* :mod:`gcs.mock.modes`: flight modes and how PX4 / ArduPilot encode them;
* :mod:`gcs.mock.vehicle`: the autopilot logic (arming, modes, takeoff, land, hold,
  offboard setpoints and their timeout), clock-free;
* :mod:`gcs.mock.telemetry`: the MAVLink messages and their stream schedule;
* :mod:`gcs.mock.params`: the imitated autopilot's parameters (PARAM_* protocol, one
  table per autopilot, the parameter file) and the vehicle settings they drive;
* :mod:`gcs.mock.missions`: the MISSION_* answers of a vehicle without missions;
* :mod:`gcs.mock.server`: :class:`MockVehicle`, the UDP endpoint and real-time loop;
* :mod:`gcs.mock.group`: :func:`serve_group`, many vehicles in one thread and one loop;
* :mod:`gcs.mock.spawn`: :func:`spawn_mocks`, one process per vehicle, and
  :func:`spawn_groups`, one process per group of vehicles.

Connection convention (as PX4 SITL / MAVSDK): mock i sends to
``udpout:127.0.0.1:(base_port + i)``; the station listens with
``udpin:127.0.0.1:(base_port + i)``.

Importing the package loads none of them; each name below loads its module on first use
(so that the command line can read :class:`MockConfig`'s settings without pymavlink).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .config import DEFAULT_ORIGIN, MockConfig
    from .group import serve_group
    from .server import MockVehicle
    from .spawn import MockError, spawn_configs, spawn_groups, spawn_mocks, station_connections, stop_mocks

_HOMES = {
    "DEFAULT_ORIGIN": "config",
    "MockConfig": "config",
    "MockError": "spawn",
    "MockVehicle": "server",
    "serve_group": "group",
    "spawn_configs": "spawn",
    "spawn_groups": "spawn",
    "spawn_mocks": "spawn",
    "station_connections": "spawn",
    "stop_mocks": "spawn",
}

__all__ = [
    "DEFAULT_ORIGIN",
    "MockConfig",
    "MockError",
    "MockVehicle",
    "serve_group",
    "spawn_configs",
    "spawn_groups",
    "spawn_mocks",
    "station_connections",
    "stop_mocks",
]


def __getattr__(name: str) -> Any:
    """The exported name ``name``, its module imported on first use."""
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{home}"), name)
