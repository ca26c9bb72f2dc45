"""Traffic algorithms (CV, FIFO), scenarios, parameter sets, the fast path, experiments."""
