# Five ArduCopter SITL quads (ArduCopter 4.7, default "+" frame, copter.parm) fly the
# path and formation of missions/waypoints.yaml:
#
#   gcs fly missions/sitl-arducopter.yaml --sitl PATH/TO/arducopter
#
# starts one SITL instance per drone at its home (below its slot at the path start),
# waits for their EKFs (about 40 s), and flies. Without --sitl the vehicles are
# expected on udpin:0.0.0.0:14541..14545 (e.g. SITL started by hand with
# --serial0 udpclient:HOST:1454N).
#
# The model constants are the SITL quad's (about 3 kg in the simulator), identified
# with `gcs identify --fly missions/sitl-arducopter.yaml --sitl ...` (team medians of
# five vehicles: attitude loops 6.6 and 7.4 1/s, 35 ms from a command leaving the
# station to the attitude responding, which the station compensates; hover 0.367 at
# 25 m/s^2 per unit of thrust). A tilt weight of R = 5 keeps the law gentle enough for
# ArduPilot's late loop (R = 1 is refused by the plan's dead-time check); the thrust
# input is a force in N on a 3 kg vehicle, so its weight is small for the same
# authority. Thrust is read as thrust (GUID_OPTIONS = 8, set by --sitl) with
# ArduPilot's own angle boost, so the station does no tilt compensation. The
# protection keeps 30 deg of tilt (ArduPilot's ANGLE_MAX default) and thrust inside
# 0.05..0.8.
name: sitl-arducopter
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
vehicle_defaults:
  model: {a_theta: 6.61, a_phi: 7.39, a_r: 4.37, mass: 3.0, delay_s: 0.035}
  thrust: {hover: 0.3668, slope: 25.05, tilt_compensation: false}
  protection: {max_tilt_deg: 30, max_yaw_rate_deg_s: 90, thrust_min: 0.05, thrust_max: 0.8}
vehicles:
  - {id: 1, connection: "udpin:0.0.0.0:14541", profile: ardupilot, home: [1.5, 0.0, 0.0]}
  - {id: 2, connection: "udpin:0.0.0.0:14542", profile: ardupilot, home: [0.0, 1.5, 0.0]}
  - {id: 3, connection: "udpin:0.0.0.0:14543", profile: ardupilot, home: [0.0, -1.5, 0.0]}
  - {id: 4, connection: "udpin:0.0.0.0:14544", profile: ardupilot, home: [-1.5, 3.0, 0.0]}
  - {id: 5, connection: "udpin:0.0.0.0:14545", profile: ardupilot, home: [-1.5, -3.0, 0.0]}
team:
  leader: 1
  alpha: [0.2, 0.2, 0.2, 0.2, 0.2]
  # per drone (pitch, roll, thrust force, yaw rate): the thrust input is a force in N on
  # a 3 kg vehicle, so its weight is small for the same authority as the tilts'
  R:
    - [5, 5, 0.02, 5]
    - [5, 5, 0.02, 5]
    - [5, 5, 0.02, 5]
    - [5, 5, 0.02, 5]
    - [5, 5, 0.02, 5]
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
  strategy: closed
  # semi-open: each window is flown open loop on the first-order model of ArduPilot's
  # attitude loop, which drifts from the real one: TATD 3-D 1.3x the closed loop's with
  # Ts 0.25 s, 1.7x with 0.5 s, 19x with 2 s
  Ts: 0.25
  command_rate_hz: 50
  design: sampled
  predictor_knows_protection: true
  tatd_start_s: 5
  # offset-free: each vehicle's constant acceleration disturbance (drag on a leg, trim)
  # is estimated and the law flies about the equilibrium it makes; ArduCopter SITL also
  # reports its horizontal velocity about 17 mm/s below its position's rate of change,
  # which left the team 25 mm off its slots until removed from the measurement
  disturbance_tau_s: 2.0
  velocity_bias_tau_s: 5.0
failsafe:
  link_timeout_s: 1.5
  on_link_loss: hold
  takeoff_alt_m: 1.0
