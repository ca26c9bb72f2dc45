"""--home: negative values parse in both spellings, polar latitudes are refused in one
line (exit 2), longitudes wrap to [-180, 180) on the wire."""
from __future__ import annotations

import subprocess

import numpy as np

from logs.geo import geodetic_to_ned, ned_to_geodetic
from test_sitl_util import PY, connect, free_base, sitl


def _sitl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "uavtraffic", "sitl", "--base-port", str(free_base(1)),
                           "--duration", "0.4", "--speed", "4", "--quiet", *args],
                          capture_output=True, text=True, timeout=60)


def test_negative_home_parses_in_both_spellings() -> None:
    for args in (["--home", "-33.9,151.2,0"], ["--home=-33.9,151.2,0"]):
        p = _sitl(*args)
        assert p.returncode == 0, p.stderr


def test_polar_home_refused_in_one_line() -> None:
    for home in ("90,0,488", "-90,0,488", "89.95,10,0", "nan,0,0"):
        p = _sitl("--home", home)
        assert p.returncode == 2, (home, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "--home" in lines[0] and "Traceback" not in p.stderr, p.stderr


def test_longitude_wraps_across_the_antimeridian() -> None:
    home = (89.9, 179.999, 0.0)
    lla = ned_to_geodetic(np.array([[0.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, -5.0, 0.0]]), home)
    assert -180 <= lla[:, 1].min() and lla[:, 1].max() < 180
    assert lla[1, 1] < 0 < lla[2, 1]                     # 5 m east crosses the antimeridian
    back = geodetic_to_ned(lla, home)
    assert np.allclose(back[:, 1], [0.0, 5.0, -5.0], atol=1e-3)
    # on the wire: vehicle 1 spawns 5 m east of home, past 180° E
    with sitl(2, "--home", "89.9,179.999,0", "--speed", "2") as s:
        m = connect(s.remote(1))
        g = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
        assert g is not None and -1_800_000_000 <= g.lon < -1_799_000_000, g
        assert s.proc.poll() is None
        s.stop()
