# The flyable default mission: five drones fly the paper's team game (docs/method.md §1:
# leader 1, alpha 0.2 each, edges (1,2) (1,3) (2,4) (3,5), weights 5, q 5) in a
# V formation around a short closed loop, then hold for 3 s at the start point.
#
# Central path (ENU m): a 3.5 m x 1.5 m rectangle that climbs from 1.5 m to 2.0 m on
# its northward leg and comes back down on the southward one; fillets r_min 0.5 m,
# 0.25 m/s: 9.52 m of path, 38.1 s of travel + 3 s hold (see tests/test_mission.py,
# which checks the numbers below along the whole desired path at 0.05 s):
#   - lowest desired altitude 1.2 m (drones 4 and 5, path at 1.5 m, offset -0.3 m);
#   - smallest distance between two drones 2.14 m (constant: the formation is rigid).
# Offsets: drone 1 at the tip, 1.5 m east of the path point; 2 and 3 at its side
# 1.5 m north/south; 4 and 5 behind them on the wings, 3 m north/south.
#
# Vehicles listen on udpin:0.0.0.0:14541..14545 with the autopilot detected from its
# HEARTBEAT (profile auto); `gcs fly --dry-run` replaces them with mocks that start on
# the ground at `home`, right below their formation slots at the path start.
#
# R = 1 (not the paper's 5600 ...) keeps the sampled 50 Hz design sane; the
# semi-open loop re-plans every 2 s. initial_states (offline runs only): every drone
# hovering at its slot at the path start, zero velocity, with errors of a few cm.
name: waypoints
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
vehicle_defaults:
  model: {a_theta: 10.0, a_phi: 10.0, a_r: 5.0, mass: 0.027}
  thrust: {hover: 0.5}
  protection: {max_tilt_deg: 45, max_yaw_rate_deg_s: 360, thrust_min: 0.0, thrust_max: 1.0}
vehicles:
  - {id: 1, connection: "udpin:0.0.0.0:14541", profile: auto, home: [1.5, 0.0, 0.0]}
  - {id: 2, connection: "udpin:0.0.0.0:14542", profile: auto, home: [0.0, 1.5, 0.0]}
  - {id: 3, connection: "udpin:0.0.0.0:14543", profile: auto, home: [0.0, -1.5, 0.0]}
  - {id: 4, connection: "udpin:0.0.0.0:14544", profile: auto, home: [-1.5, 3.0, 0.0]}
  - {id: 5, connection: "udpin:0.0.0.0:14545", profile: auto, home: [-1.5, -3.0, 0.0]}
team:
  leader: 1
  alpha: [0.2, 0.2, 0.2, 0.2, 0.2]
  R: [1, 1, 1, 1, 1]
  q: 5
  leader_tracks_formation: true
  edges: [[1, 2], [1, 3], [2, 4], [3, 5]]
  weights: 5
  offsets:
    - [1.5, 0.0, 0.3]
    - [0.0, 1.5, 0.0]
    - [0.0, -1.5, 0.0]
    - [-1.5, 3.0, -0.3]
    - [-1.5, -3.0, -0.3]
path:
  waypoints:
    - [0.0, 0.0, 1.5]
    - [3.5, 0.0, 1.5]
    - [3.5, 1.5, 2.0]
    - [0.0, 1.5, 2.0]
    - [0.0, 0.0, 1.5]
  speed: 0.25
  r_min: 0.5
  heading_deg: 0
  hold_s: 3
controller:
  strategy: semi-open
  Ts: 2.0
  command_rate_hz: 50
  design: sampled
  predictor_knows_protection: true
  tatd_start_s: 5
failsafe:
  link_timeout_s: 1.5
  on_link_loss: hold
  takeoff_alt_m: 1.0
initial_states:
  #  x      xdot theta  y      ydot phi  z     zdot psi   r
  - [1.55,  0.0, 0.0,  0.03,  0.0, 0.0, 1.76, 0.0, 0.0,  0.0]
  - [-0.04, 0.0, 0.0,  1.52,  0.0, 0.0, 1.47, 0.0, 0.02, 0.0]
  - [0.02,  0.0, 0.0, -1.55,  0.0, 0.0, 1.53, 0.0, -0.02, 0.0]
  - [-1.47, 0.0, 0.0,  2.96,  0.0, 0.0, 1.24, 0.0, 0.0,  0.0]
  - [-1.53, 0.0, 0.0, -3.04,  0.0, 0.0, 1.17, 0.0, 0.01, 0.0]
