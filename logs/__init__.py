"""Run records: the paper's metrics, MCAP writing/reading, replay and plots."""
