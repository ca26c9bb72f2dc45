"""The companion side: a MAVLink link to one autopilot, and companions that fly algorithms."""
