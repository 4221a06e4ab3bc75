# Three ArduCopter vehicles (velocity setpoints), as flown on real ArduCopter 4.7 SITL (homes 10 m apart
# along east, TCP 5760/5770/5780): a triangle from the line of homes, then 15 m north and stop.
# On the arducopter vehicle model (`swarm-mav run ... --mock-arg=--vehicle-model=arducopter`) it
# reproduces that flight; `swarm-mav check` certifies it with the autopilot (docs/theory.md).
version: 1
name: sitl_ardupilot_triangle
description: "3 ArduCopter SITL: triangle, then 15 m north by the reference velocity"
duration_s: 45.0
dimension: 2
vehicles:
  count: 3
  autopilot: ardupilot
  model: arducopter  # the mock flies the calibrated ArduCopter model; check certifies with it
  altitude_m: 10.0
  origin: {lat_deg: -35.363261, lon_deg: 149.165230, alt_m: 584.0}
  initial_positions: [[0.0, 0.0], [0.0, 10.0], [0.0, 20.0]]
  connections: ["tcp:127.0.0.1:5760", "tcp:127.0.0.1:5770", "tcp:127.0.0.1:5780"]
graph: {topology: complete}
formation:
  type: constant
  offsets: [[-2.5, -4.33], [5.0, 0.0], [-2.5, 4.33]]   # triangle, each vehicle to the corner on its side
reference:
  type: piecewise
  blend_s: 3.0
  segments:
    - {at_s: 0.0, velocity: [0.0, 0.0]}
    - {at_s: 15.0, velocity: [1.0, 0.0]}
    - {at_s: 30.0, velocity: [0.0, 0.0]}
  pins: all
controller: {k: 2.0, gamma: 3.0, c: 1.0}
observer: {type: kalman, initial: measured, accel_noise_std_mps2: 1.0, position_noise_std_m: 0.05}
control_rate_hz: 25.0
setpoint: {mode: velocity, max_accel_mps2: 3.0, max_speed_mps: 4.0}
safety: {geofence_radius_m: 150.0, max_altitude_m: 40.0, min_separation_m: 2.0, end_action: hold, link_timeout_s: 2.0}
link: {telemetry_rate_hz: 25.0}
