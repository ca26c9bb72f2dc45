"""Pre-flight validation against a flight profile: cases, verdicts, reports, recorded logs
and the in-the-loop flights (run as `uavtraffic run` subprocesses)."""
