"""The fleet port-layout rule (sitl.config.fleet_remote_base): PX4's multi-vehicle layout up to
40 vehicles, beyond it remotes that the SITL's own config accepts (no overlap with the binds)."""
from __future__ import annotations

import pytest

from sitl.config import ServerConfig, fleet_remote_base


def test_px4_layout_up_to_40() -> None:
    assert fleet_remote_base(14580, 1) == 14540      # PX4 SITL: 14580+i sends to 14540+i
    assert fleet_remote_base(14580, 40) == 14540
    cfg = ServerConfig(n=40, gcs=False)
    assert cfg.ports(39)["offboard_remote"] == fleet_remote_base(14580, 40) + 39


@pytest.mark.parametrize("n", [1, 40, 41, 100, 250])
def test_every_fleet_size_is_a_valid_sitl_config(n: int) -> None:
    base = 20000
    cfg = ServerConfig(n=n, base_port=base, remote_base=fleet_remote_base(base, n), gcs=False)
    binds = {cfg.ports(i)["offboard_bind"] for i in range(n)}
    remotes = {cfg.ports(i)["offboard_remote"] for i in range(n)}
    assert not binds & remotes


def test_px4_layout_does_not_fit_41() -> None:
    with pytest.raises(ValueError, match="overlap"):
        ServerConfig(n=41, base_port=20000, gcs=False)
