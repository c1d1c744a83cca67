"""A short, safe excitation mission derived from a mission (pure: mission in, mission out).

Same origin, vehicles (connections, system ids, homes), team, model, protection,
controller and failsafe settings; only the path changes, to a zigzag that starts at
the mission's first waypoint (so the vehicles take off where they would for the
mission itself):

* horizontal: four legs of :data:`LEG_M` m that alternate +-:data:`SWING_M` m across
  the direction of the mission's first leg, with tight fillets (:data:`R_MIN_M`), so
  both tilt axes see steps of a few degrees (at :data:`SPEED_M_S` the fillets ask for
  about speed^2 / r_min = 1.25 m/s^2, 7 degrees of tilt, far inside any protection);
* vertical: the legs climb and descend +-:data:`CLIMB_M` m (the thrust map);
* heading: the path heading turned by :data:`YAW_STEP_DEG` from the mission's, so the
  heading loop gets a step at the hand-over;
* at most about 16 s of path plus a 2 s hold, lifted where needed so that every drone
  stays at least :data:`MIN_ALT_M` m above the ground;
* the tilt and yaw-rate control weights raised :data:`GENTLE_R` times: the model being
  identified may be wrong, and a slower, delayed real loop under the mission's full
  gains can oscillate; the thrust's weight (on newtons) divided by m^2 for vehicles
  heavier than 1 kg, so that a heavy vehicle's thrust still moves (per m/s^2 its
  weight is the same as a 1 kg vehicle's).
"""

from __future__ import annotations

import numpy as np

from ..mission import Mission

__all__ = [
    "CLIMB_M",
    "GENTLE_R",
    "LEG_M",
    "MIN_ALT_M",
    "R_MIN_M",
    "SPEED_M_S",
    "SWING_M",
    "YAW_STEP_DEG",
    "excitation_mission",
    "path_duration_s",
]

LEG_M = 1.2
"""Along-track length of one zigzag leg, m."""
SWING_M = 0.7
"""Cross-track excursion of each zigzag corner, m."""
CLIMB_M = 0.3
"""Vertical excursion of each corner, m."""
R_MIN_M = 0.2
"""Fillet radius, m."""
SPEED_M_S = 0.5
"""Speed along the path, m/s."""
HOLD_S = 2.0
"""Hold at the end, s."""
YAW_STEP_DEG = 20.0
"""Heading step from the mission's heading, degrees."""
MIN_ALT_M = 1.0
"""Lowest desired altitude of any drone, m."""
GENTLE_R = 10.0
"""Factor on each drone's control weights of the tilt and yaw-rate inputs: lower
feedback gains, so a vehicle whose real loop is slower or more delayed than the
mission's (guessed) model says still flies a stable, small-angle zigzag."""


def excitation_mission(mission: Mission) -> Mission:
    """The excitation mission of ``mission`` (module doc), validated."""
    spec = mission.spec
    wps = np.array(spec.path.waypoints, dtype=float)
    p0 = wps[0]
    d = wps[1] - wps[0]
    d[2] = 0.0
    n = float(np.linalg.norm(d))
    along = d / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    across = np.array([-along[1], along[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    pts = [p0]
    for k in range(1, 5):
        side = 1.0 if k % 2 else -1.0
        pts.append(p0 + along * LEG_M * k + across * SWING_M * side + up * CLIMB_M * side)
    pts.append(p0 + along * LEG_M * 4.5)
    path = np.array(pts)
    low = float(np.min(path[:, 2]) + min(o[2] for o in spec.team.offsets))
    if low < MIN_ALT_M:
        path[:, 2] += MIN_ALT_M - low
    heading = spec.path.heading_deg + YAW_STEP_DEG
    if heading > 360.0:
        heading -= 360.0
    R = []
    for r, m in zip(spec.team.R, mission.vehicle_models(), strict=True):
        rr = [float(r)] * 4 if not isinstance(r, list) else [float(v) for v in r]
        thrust_w = rr[2] * min(1.0, 1.0 / (m.mass * m.mass))
        R.append([rr[0] * GENTLE_R, rr[1] * GENTLE_R, thrust_w, rr[3] * GENTLE_R])
    return mission.with_updates(
        {
            "name": f"{spec.name}-excitation",
            "team": {"R": R},
            "path": {
                "waypoints": [[round(float(c), 4) for c in p] for p in path],
                "speed": SPEED_M_S,
                "r_min": R_MIN_M,
                "heading_deg": heading,
                "hold_s": HOLD_S,
            },
            "initial_states": None,
        }
    )


def path_duration_s(mission: Mission) -> float:
    """Length of the central path over the speed plus the hold, s (straight-line bound)."""
    w = np.array(mission.spec.path.waypoints, dtype=float)
    return float(
        np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1)) / mission.spec.path.speed + mission.spec.path.hold_s
    )
