# A 28 m shape change (formation error) at 5 s on three ArduCopter vehicles, velocity setpoints:
# the anti-windup target of docs/theory.md (settles below 0.1 m within 8 s on the arducopter model).
version: 1
name: arducopter_shape_change_28m_velocity
description: '3 ArduCopter SITL: triangle, then 15 m north by the reference velocity'
duration_s: 25.0
dimension: 2
vehicles:
  count: 3
  autopilot: ardupilot
  model: arducopter  # the mock flies the calibrated ArduCopter model; check certifies with it
  altitude_m: 10.0
  origin:
    lat_deg: -35.363261
    lon_deg: 149.16523
    alt_m: 584.0
  initial_positions:
  - - -4.33
    - 7.5
  - - 5.0
    - 10.0
  - - -4.33
    - 12.5
graph:
  topology: complete
formation:
  type: piecewise
  blend_s: 1.0
  shapes:
  - at_s: 0.0
    offsets:
    - - -4.33
      - -2.5
    - - 5.0
      - 0.0
    - - -4.33
      - 2.5
  - at_s: 5.0
    offsets:
    - - -18.33
      - -10.583
    - - 21.166
      - 0.0
    - - -18.33
      - 10.583
reference:
  type: zero
controller:
  k: 2.0
  gamma: 3.0
  c: 1.0
observer:
  type: kalman
  initial: measured
  accel_noise_std_mps2: 1.0
  position_noise_std_m: 0.05
control_rate_hz: 25.0
setpoint:
  mode: velocity
  max_accel_mps2: 3.0
  max_speed_mps: 4.0
safety:
  geofence_radius_m: 150.0
  max_altitude_m: 40.0
  min_separation_m: 2.0
  end_action: hold
  link_timeout_s: 2.0
link:
  telemetry_rate_hz: 25.0
