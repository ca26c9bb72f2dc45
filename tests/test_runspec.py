"""The run's settings as data (sitl.runspec.RunSpec): the JSON round trip, bad files as one
line and exit 2, and `sitl --config` / `companions --config` flying exactly as their flags."""
from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import UAV, one_error_line, uav
from test_sitl_util import free_base
from logs.errors import UsageError
from logs.reader import read_run
from sitl.runspec import ClockSpec, FleetSpec, PortSpec, RadioSpec, RunSpec, WorldSpec
from uavtraffic.cli import build_parser
from uavtraffic.commands.fleet_args import spec_from_args

EVERY_FIELD = RunSpec(
    world=WorldSpec(scenario="star", dim=3, n=7, mfp_m=31.5, r_target_m=4.25, seed=11,
                    duration_s=95.5, start_s=23.4, home_lat_deg_lon_deg_alt_m=(-33.9, 151.2, 12.5),
                    gps_xy_m2_s2=0.0075, wind_xy_m2_s3=0.125),
    radio=RadioSpec(t_del_s=2.5, r_c_m=60.0, loss_ratio=0.3, loss_distance_m=70.0, batch=False),
    fleet=FleetSpec(flavour="ardupilot", companion_procs=2, faults_agent_t_s=((3, 50.5), (1, 40.0)),
                    signing_key_hex="ab" * 32),
    clock=ClockSpec(speed=2.5, lockstep_timeout_s=0.75, ready_timeout_s=45.0),
    ports=PortSpec(base_port=24580, live_port=8800, live_host="127.0.0.2", shards=2,
                   shard_hosts=("127.0.0.1", "127.0.0.2"), shard_port=30000),
    algorithm="fifo", paramset="fifo_default", log_path="runs/x.mcap")


def _leaves(obj, prefix=""):
    """Every (dotted key, value) of a nested dataclass."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            yield from _leaves(v, prefix + f.name + ".")
        else:
            yield prefix + f.name, v


def test_json_round_trip_is_exact_and_covers_every_field():
    back = RunSpec.from_json(EVERY_FIELD.to_json())
    assert back == EVERY_FIELD and isinstance(back.fleet.faults_agent_t_s[0], tuple)
    default = dict(_leaves(RunSpec()))
    changed = dict(_leaves(EVERY_FIELD))
    assert set(changed) == set(default) and len(changed) == 32
    data = json.loads(EVERY_FIELD.to_json())
    assert {f"{a}.{b}" if isinstance(v, dict) else a: None for a, v in data.items()
            for b in (v if isinstance(v, dict) else [None])}.keys() == changed.keys()
    assert [k for k in changed if changed[k] == default[k]] == []   # every field exercised
    assert RunSpec.from_json("{}") == RunSpec()                     # left out: the defaults


def test_the_defaults_are_runs():
    from traffic_algos.sim.scenarios import R_TARGET_M
    from uavtraffic.commands.fleet_args import _home

    spec = spec_from_args(build_parser().parse_args(["run"]))
    home = _home(RunSpec().world.home_lat_deg_lon_deg_alt_m)   # as every process reads it
    assert spec == dataclasses.replace(RunSpec(), world=dataclasses.replace(
        RunSpec().world, home_lat_deg_lon_deg_alt_m=home))
    assert RunSpec().world.r_target_m == R_TARGET_M


def test_flags_to_spec_to_config_file_back_to_the_same_spec(tmp_path):
    flags = ["run", "--n", "7", "--scenario", "star", "--dim", "3", "--mfp", "31.5",
             "--r-target", "4.25", "--seed", "11", "--duration", "95.5", "--start-s", "23.4",
             "--home", "-33.9,151.2,12.5", "--gps-noise", "0.0075", "--wind-noise", "0.125",
             "--t-del", "2.5", "--r-c", "60", "--loss-ratio", "0.3", "--loss-distance", "70",
             "--no-radio-batch", "--flavour", "ardupilot", "--companion-procs", "2",
             "--fault", "3@50.5", "--fault", "1@40", "--signing-key", "ab" * 32,
             "--speed", "2.5", "--lockstep-timeout", "0.75", "--ready-timeout", "45",
             "--base-port", "24580", "--live", "8800", "--live-host", "127.0.0.2",
             "--shards", "2", "--shard-hosts", "127.0.0.1,127.0.0.2", "--shard-port", "30000",
             "--algo", "fifo", "--params", "fifo_default", "--log", "runs/x.mcap"]
    spec = spec_from_args(build_parser().parse_args(flags))
    assert spec == EVERY_FIELD
    f = tmp_path / "run.json"
    r = uav(*flags, "--write-config", str(f))
    assert r.returncode == 0 and r.stdout == "", r.stderr
    assert RunSpec.read(str(f)) == spec
    again = spec_from_args(build_parser().parse_args(["run", "--config", str(f)]))
    assert again == spec
    later = spec_from_args(build_parser().parse_args(["run", "--config", str(f), "--n", "9"]))
    assert later == dataclasses.replace(spec, world=dataclasses.replace(spec.world, n=9))


@pytest.mark.parametrize("text, says", [
    ('{"world": {"nn": 3}}', "unknown key world.nn"),
    ('{"radioo": {}}', "unknown key radioo"),
    ('{"world": {"n": "20"}}', 'world.n must be an integer, got "20"'),
    ('{"world": {"n": 1}}', "world.n must be at least 2"),
    ('{"radio": {"batch": 1}}', "radio.batch must be true or false, got 1"),
    ('{"world": {"home_lat_deg_lon_deg_alt_m": [1, 2]}}', "must have 3 items"),
    ('{"fleet": {"faults_agent_t_s": [[1, "x"]]}}', "fleet.faults_agent_t_s[0][1] must be a finite number"),
    ('{"world": 5}', "world must be a JSON object"),
    ("[1]", "must be a JSON object"),
    ("{nope", "not JSON"),
])
def test_a_bad_config_is_a_usage_error_naming_the_key(text, says):
    with pytest.raises(UsageError, match=None) as exc:
        RunSpec.from_json(text)
    assert says in str(exc.value)


@pytest.mark.parametrize("command", ["run", "sitl", "companions"])
def test_a_bad_config_file_is_one_line_exit_2(tmp_path, command):
    f = tmp_path / "bad.json"
    f.write_text('{"world": {"mfp_m": "far"}}')
    r = uav(command, "--config", str(f), timeout=120)
    assert r.returncode == 2
    line = one_error_line(r)
    assert f"uavtraffic {command}: error:" in line and "world.mfp_m must be a finite number" in line
    r = uav(command, "--config", str(tmp_path / "missing.json"), timeout=120)
    assert r.returncode == 2
    assert "argument --config: cannot read " in one_error_line(r)


# ------------------------------------------------------------ the same flight, flags or file
def _fly(tmp: Path, sitl_argv: list[str], comp_argv: list[str]) -> Path:
    """Companions first, then the SITL until its --duration; the SITL's log."""
    ready = tmp / "companions.ready"
    out, err = open(tmp / "companions.out", "w"), open(tmp / "companions.err", "w+")
    # files, not pipes: a pipe nobody reads fills up under load and would stall the
    # companions, and with them the lockstep SITL
    comp = subprocess.Popen(UAV + ["companions", *comp_argv, "--ready-file", str(ready), "--json"],
                            stdout=out, stderr=err, text=True, start_new_session=True)
    try:
        end = time.monotonic() + 120
        while not ready.exists():
            assert comp.poll() is None, (tmp / "companions.err").read_text()
            assert time.monotonic() < end, "companions not ready"
            time.sleep(0.05)
        log = tmp / "run.mcap"
        sitl = subprocess.run(UAV + ["sitl", *sitl_argv, "--log", str(log), "--no-gcs", "--quiet",
                                     "--lockstep-wait-all"],
                              capture_output=True, text=True, timeout=240)
        assert sitl.returncode == 0, sitl.stderr
    finally:
        comp.send_signal(signal.SIGINT)
        comp.wait(timeout=30)
        out.close()
        err.close()
    return log


def test_sitl_and_companions_fly_the_same_from_config_as_from_flags(tmp_path):
    base = free_base(3)
    spec = RunSpec(world=WorldSpec(n=3, mfp_m=30.0, seed=4, start_s=18.0, gps_xy_m2_s2=0.004),
                   radio=RadioSpec(t_del_s=0.6, r_c_m=70.0),
                   ports=PortSpec(base_port=base), algorithm="cv")
    remote = spec.ports.remote_base(3)
    common = ["--n", "3", "--seed", "4"]
    sitl_flags = [*common, "--lockstep", "--base-port", str(base), "--remote-base", str(remote),
                  "--t-del", "0.6", "--r-c", "70", "--gps-noise", "0.004", "--duration", "26"]
    comp_flags = [*common, "--algo", "cv", "--mfp", "30", "--start-s", "18", "--lockstep",
                  "--connect-base", f"udpin:127.0.0.1:{remote}"]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    by_flags = read_run(_fly(tmp_path / "a", sitl_flags, comp_flags))
    f = tmp_path / "run.json"
    spec.write(str(f))
    by_file = read_run(_fly(tmp_path / "b", ["--config", str(f), "--duration", "26"],
                            ["--config", str(f)]))
    assert by_flags.times_s[-1] >= 25.0 and len(by_flags.times_s) == len(by_file.times_s)
    moved = np.abs(by_flags.pos_ned_m[-1] - by_flags.pos_ned_m[0]).max()
    assert moved > 5.0                                    # they took off and flew the scenario
    np.testing.assert_array_equal(by_flags.pos_ned_m, by_file.pos_ned_m)
    np.testing.assert_array_equal(by_flags.vel_ned_m_s, by_file.vel_ned_m_s)
    conf_a, conf_b = by_flags.config, by_file.config
    assert {k: v for k, v in conf_a.items() if k != "log"} == {k: v for k, v in conf_b.items() if k != "log"}
    assert json.loads(f.read_text())["radio"]["t_del_s"] == 0.6
