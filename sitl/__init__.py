"""The simulated world (vehicle model, GPS noise, radio) and the MAVLink autopilots."""
