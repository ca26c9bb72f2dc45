"""Run records: the paper's metrics, MCAP writing/reading, replay and plots."""
from logs.jitcache import refresh_stale_caches

refresh_stale_caches(__file__)      # numba's caches here, after an edit (logs.jitcache)
