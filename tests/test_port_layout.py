"""The fleet port-layout rule (sitl.config.fleet_remote_base): PX4's multi-vehicle layout up to
40 vehicles, beyond it remotes that the SITL's own config accepts (no overlap with the binds);
past 250 vehicles, port groups of 250 system ids (logs.identity)."""
from __future__ import annotations

import pytest

from logs.identity import sysid_of, uas_id_of
from sitl.config import ServerConfig, fleet_remote_base


def test_px4_layout_up_to_40() -> None:
    assert fleet_remote_base(14580, 1) == 14540      # PX4 SITL: 14580+i sends to 14540+i
    assert fleet_remote_base(14580, 40) == 14540
    cfg = ServerConfig(n=40, gcs=False)
    assert cfg.ports(39)["offboard_remote"] == fleet_remote_base(14580, 40) + 39


@pytest.mark.parametrize("n", [1, 40, 41, 100, 250, 251, 1000])
def test_every_fleet_size_is_a_valid_sitl_config(n: int) -> None:
    base = 20000
    cfg = ServerConfig(n=n, base_port=base, remote_base=fleet_remote_base(base, n), gcs=False)
    binds = {cfg.ports(i)["offboard_bind"] for i in range(n)}
    remotes = {cfg.ports(i)["offboard_remote"] for i in range(n)}
    assert not binds & remotes


def test_px4_layout_does_not_fit_41() -> None:
    with pytest.raises(ValueError, match="overlap"):
        ServerConfig(n=41, base_port=20000, gcs=False)


def test_past_250_vehicles_come_in_port_groups() -> None:
    n = 1000
    cfg = ServerConfig(n=n, remote_base=fleet_remote_base(14580, n))
    assert [sysid_of(i) for i in (0, 249, 250, 999)] == [1, 250, 1, 250]
    assert cfg.port_groups == 4 and {cfg.ports(i)["gcs_remote"] for i in range(n)} == \
        {14550, 14551, 14552, 14553}
    for g in range(4):            # one ground-station port: 250 distinct system ids
        members = [i for i in range(n) if cfg.ports(i)["gcs_remote"] == 14550 + g]
        assert sorted(sysid_of(i) for i in members) == list(range(1, 251))
    binds = [p for i in range(n) for k, p in cfg.ports(i).items() if k.endswith("bind")]
    assert len(set(binds)) == 2 * n
    assert len({uas_id_of(i) for i in range(n)}) == n and len(uas_id_of(999)) == 18


def test_up_to_250_the_px4_rule_is_unchanged() -> None:
    cfg = ServerConfig(n=250, remote_base=fleet_remote_base(14580, 250))
    assert cfg.port_groups == 1
    assert all(sysid_of(i) == i + 1 and cfg.ports(i)["gcs_remote"] == 14550 for i in range(250))
    assert uas_id_of(0) == b"uavtraffic-001".ljust(18, b"\0")


def test_a_remote_on_a_bind_or_too_many_vehicles_is_refused() -> None:
    with pytest.raises(ValueError, match="port 18570 is vehicle 1's gcs bind"):
        ServerConfig(n=300, remote_base=18570)
    with pytest.raises(ValueError, match="at most 1000 vehicles"):
        ServerConfig(n=1001, remote_base=fleet_remote_base(14580, 1001))
