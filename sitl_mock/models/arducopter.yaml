# fitted by benchmarks/calibrate_vehicle_models.py; see docs/theory.md
name: arducopter
description: ArduCopter 4.7 SITL quad +, stock copter.parm
pos_p: 1.0
vel_p: 1.386
vel_i: 0.001845
accel_mode: direct
accel_gain: 1.036
drag_per_s: 5.492e-20
lag_s: 0.01
delay_s: 0.08
max_accel_mps2: 5.0
max_jerk_mps3: 5.0
vel_error_std_mps: 0.02565
vel_error_tau_s: 3.0
pos_error_std_m: 0.0
pos_error_tau_s: 5.0
telemetry_latency_ms: 0.0
telemetry_jitter_ms: 0.0
fit:
  velocity_position_rms_m: 0.04115
  accel_position_rms_m: 0.04253
  vel_p_ci95: 0.01004
  vel_i_ci95: 0.008375
  drag_per_s_ci95: 0.001444
  lag_s_ci95: 0.00392
  accel_accel_gain: 1.036
  accel_drag_per_s: 1.647e-19
  accel_lag_s: 0.05145
  accel_accel_gain_ci95: 0.005154
  accel_drag_per_s_ci95: 0.005108
  accel_lag_s_ci95: 0.001483
