# The scenario of the paper (docs/method.md §1), kept exactly for reproducing its studies.
# Not flyable: drone 5's offset (z = -4) puts it below the ground.
# Emulation design (continuous-time game) as the paper did, commanded at 200 Hz:
# the altitude pole near -230 1/s gives |lambda h| = 1.15 < 2 there (TATD within
# 0.2 % of 500 Hz); at 50 Hz this design is unstable and `gcs sim` refuses it.
name: paper
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
vehicle_defaults:
  model: {a_theta: 10.0, a_phi: 10.0, a_r: 5.0, mass: 0.027}
  thrust: {hover: 0.5}
  protection: {max_tilt_deg: 45, max_yaw_rate_deg_s: 360, thrust_min: 0.0, thrust_max: 1.0}
vehicles:
  - {id: 1, connection: mock}
  - {id: 2, connection: mock}
  - {id: 3, connection: mock}
  - {id: 4, connection: mock}
  - {id: 5, connection: mock}
team:
  leader: 1
  alpha: [0.2, 0.2, 0.2, 0.2, 0.2]
  R: [1, 1, 1, 1, 1]
  q: 5
  leader_tracks_formation: true
  edges: [[1, 2], [1, 3], [2, 4], [3, 5]]
  weights: 5
  offsets:
    - [1, 4, 3]
    - [-1, -2, 1]
    - [3, 1, -2]
    - [-3, -3, -1]
    - [-4, -4, -4]
path:
  waypoints:
    - [0, 0, 1]
    - [1, 0, 1]
    - [1, 1, 2]
    - [2, 1, 1]
    - [2, 0, 1]
    - [3.5, 0.5, 1]
    - [3.5, 1.5, 3.5]
    - [2.5, 2.5, 3.5]
    - [3, 3.5, 2.5]
    - [2, 4, 1.5]
  speed: 0.2
  r_min: 0.15
  heading_deg: 0
  hold_s: 0
controller:
  strategy: closed
  Ts: 10
  command_rate_hz: 200
  design: continuous
  predictor_knows_protection: true
  tatd_start_s: 5
initial_states:
  - [-1, -1, 0, 0, 0, 0, 1, -1, 1, 0]
  - [1, 0, 0, 2, -1, 0, 3, 0, 0.5, 1]
  - [0, 3, 3, 4, -2, 0, 0, 3, 1, 1]
  - [0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
  - [-1, 1, 1, -1, 1, 1, 2, 0, -0.5, 0]
