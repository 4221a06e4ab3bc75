# A 28 m shape change (formation error) at 5 s on three ArduCopter vehicles, acceleration setpoints:
# the anti-windup target of docs/theory.md (settles below 0.1 m within 8 s on the arducopter model).
version: 1
name: arducopter_shape_change_28m_acceleration
description: '3 ArduCopter: a triangle grows by 28 m of formation error at 5 s'
duration_s: 20.0
dimension: 2
vehicles:
  count: 3
  autopilot: ardupilot
  model: arducopter  # the mock flies the calibrated ArduCopter model; check certifies with it
  altitude_m: 10.0
  origin: {lat_deg: -35.363261, lon_deg: 149.16523, alt_m: 584.0}
  initial_positions:
  - [-2.5, 5.67]
  - [5.0, 10.0]
  - [-2.5, 14.33]
graph: {topology: complete}
formation:
  type: piecewise
  blend_s: 1.0
  shapes:
  - at_s: 0.0
    offsets:
    - [-2.5, -4.33]
    - [5.0, 0.0]
    - [-2.5, 4.33]
  - at_s: 5.0
    offsets:
    - [-10.583, -18.33]
    - [21.166, 0.0]
    - [-10.583, 18.33]
reference: {type: zero}
controller: {k: 2.0, gamma: 3.0, c: 1.0}
observer: {type: kalman, initial: measured, accel_noise_std_mps2: 1.0, position_noise_std_m: 0.05}
control_rate_hz: 25.0
setpoint: {mode: acceleration, max_accel_mps2: 3.0, max_speed_mps: 4.0}
safety: {geofence_radius_m: 150.0, max_altitude_m: 40.0, min_separation_m: 2.0, end_action: hold,
  link_timeout_s: 2.0}
link: {telemetry_rate_hz: 25.0}
