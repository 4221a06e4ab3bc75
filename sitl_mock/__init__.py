"""sitl_mock: a mock PX4/ArduPilot autopilot that simulates double integrators and speaks MAVLink 2 over UDP/TCP."""
