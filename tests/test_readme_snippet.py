"""The README's MAVSDK-Python 4 and pymavlink snippets run as written against `uavtraffic sitl`.

Only the port changes (a free one instead of 14540, so the test cannot collide with a
SITL someone else runs on this machine)."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from test_sitl_util import free_base, sitl

README = Path(__file__).resolve().parent.parent / "README.md"


def snippet(name: str = "mavsdk") -> str:
    text = README.read_text()
    m = re.search(rf"<!-- {name}-snippet -->\n```python\n(.*?)```", text, re.S)
    assert m, f"README lost its {name} snippet"
    return m.group(1)


def _fly(tmp_path, name: str, url: str, *sitl_args: str) -> None:
    """Run the README's ``name`` snippet as written (its port swapped for the SITL's) and
    check that it flew north and landed."""
    code = snippet(name)
    assert code.count(url) == 1
    with sitl(1, *sitl_args, "--speed", "2") as s:
        path = tmp_path / "snippet.py"
        path.write_text(code.replace("14540", str(s.remote(0))))
        r = subprocess.run([sys.executable, str(path)], capture_output=True, text=True,
                           timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.search(r"flew (-?[0-9.]+) m north", r.stdout)
    assert m, r.stdout
    # 5 s wall at --speed 2 = 10 s of vehicle time at 2 m/s north: ~18 m (tau = 1 s)
    assert 10.0 < float(m.group(1)) < 25.0, r.stdout
    assert r.stdout.strip().endswith("landed")


def test_readme_mavsdk_snippet_flies_takes_off_first_and_lands(tmp_path):
    _fly(tmp_path, "mavsdk", '"udpin://127.0.0.1:14540"')


def test_readme_pymavlink_snippet_flies_ardupilot_guided_and_lands(tmp_path):
    _fly(tmp_path, "pymavlink", '"udpin:127.0.0.1:14540"', "--flavour", "ardupilot")


def _run_alone(tmp_path, name: str, port: int) -> subprocess.CompletedProcess:
    path = tmp_path / f"readme_{name}.py"      # not mavsdk.py: it would shadow mavsdk
    path.write_text(snippet(name).replace("14540", str(port)))
    return subprocess.run([sys.executable, str(path)], capture_output=True, text=True,
                          timeout=120)


def test_readme_snippets_say_no_autopilot_found_without_a_sitl(tmp_path):
    port = free_base(1) - 40                       # nobody sends there
    for name in ("mavsdk", "pymavlink"):
        r = _run_alone(tmp_path, name, port)
        assert r.returncode != 0 and "no autopilot found" in r.stderr, (name, r.stderr[-800:])
        assert "Traceback" not in r.stderr, r.stderr[-2000:]


def test_readme_pymavlink_snippet_against_px4_names_the_flavour(tmp_path):
    with sitl(1, "--speed", "2") as s:             # the PX4 flavour
        r = _run_alone(tmp_path, "pymavlink", s.remote(0))
    assert r.returncode != 0 and "--flavour ardupilot" in r.stderr, r.stderr[-800:]
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
