"""Traffic algorithms (CV, FIFO), scenarios, parameter sets, the fast path, experiments."""
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent   # the shipped data: paramsets/, profiles/
