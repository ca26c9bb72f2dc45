"""Writes ``log_v1_one_chunk_stream.mcap``: a small synthetic run logged by the writer before
the compact channels got chunks of their own (one chunk stream; commit cd7a95b).  Run with
that commit's tree on PYTHONPATH; tests/test_logs_old_format.py reads it with today's code."""
from logs.synth import synth_config, synth_fleet, write_synth_log

RATES = {("offboard", "out"): {"HEARTBEAT": 1, "LOCAL_POSITION_NED": 2},
         ("radio", "in"): {"UTM_GLOBAL_POSITION": 2}}
CONFIG = synth_config(3, 32.0, seed=7)

if __name__ == "__main__":
    write_synth_log("tests/data/log_v1_one_chunk_stream.mcap", synth_fleet(CONFIG),
                    mavlink_rates=RATES, start_epoch_ns=1_765_000_000_000_000_000)
