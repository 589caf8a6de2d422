"""vehicle_sim: a PX4-like MAVLink SITL stub flying the paper's UAV model (3)."""
