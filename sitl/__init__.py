"""The simulated world (vehicle model, GPS noise, radio) and the MAVLink autopilots."""
import logs
from logs.jitcache import refresh_stale_caches

refresh_stale_caches(__file__, logs.__file__)   # numba's caches here, after an edit
