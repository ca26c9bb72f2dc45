"""Traffic algorithms (CV, FIFO), scenarios, parameter sets, the fast path, experiments."""
from pathlib import Path

import logs
import sitl
from logs.jitcache import refresh_stale_caches

PACKAGE_DIR = Path(__file__).resolve().parent   # the shipped data: paramsets/, profiles/
refresh_stale_caches(__file__, sitl.__file__, logs.__file__)   # numba's caches, after an edit
