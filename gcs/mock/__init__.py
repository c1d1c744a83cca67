"""The built-in mock vehicle (profile "mock" of docs/method.md §7): a real MAVLink 2 endpoint on UDP
that flies the linear model of docs/method.md §2 and behaves like PX4 (or, on request, ArduPilot).

Modules, one job each:

* :mod:`gcs.mock.plant`: the physics (exact ZOH discretization, ground contact, gusts);
* :mod:`gcs.mock.modes`: flight modes and how PX4 / ArduPilot encode them;
* :mod:`gcs.mock.vehicle`: the autopilot logic (arming, modes, takeoff, land, hold,
  offboard setpoints and their timeout), clock-free;
* :mod:`gcs.mock.telemetry`: the MAVLink messages and their stream schedule;
* :mod:`gcs.mock.params`: the imitated autopilot's parameters (PARAM_* protocol, one
  table per autopilot, the parameter file) and the vehicle settings they drive;
* :mod:`gcs.mock.missions`: the MISSION_* answers of a vehicle without missions;
* :mod:`gcs.mock.server`: :class:`MockVehicle`, the UDP endpoint and real-time loop;
* :mod:`gcs.mock.spawn`: :func:`spawn_mocks`, one process per vehicle.

Connection convention (as PX4 SITL / MAVSDK): mock i sends to
``udpout:127.0.0.1:(base_port + i)``; the station listens with
``udpin:127.0.0.1:(base_port + i)``.
"""

from .config import DEFAULT_ORIGIN, MockConfig
from .server import MockVehicle
from .spawn import MockError, spawn_configs, spawn_mocks, station_connections, stop_mocks

__all__ = [
    "DEFAULT_ORIGIN",
    "MockConfig",
    "MockError",
    "MockVehicle",
    "spawn_configs",
    "spawn_mocks",
    "station_connections",
    "stop_mocks",
]
