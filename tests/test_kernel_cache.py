"""Generated tick loops of other versions or checkouts sharing one kernel directory are not
deleted (two checkouts used to remove each other's loops and recompile on every switch);
only generations no process has loaded for a month go."""
import os
import time

from traffic_algos.sim import tickloop

STEM = "ticks_traffic_algos_controllers_cv_control"


def _generation(d, digest, age_s=0.0):
    py = d / f"{STEM}_{digest}.py"
    py.write_text("# a generated loop\n")
    cache = d / "__pycache__"
    cache.mkdir(exist_ok=True)
    files = [py, cache / f"{py.stem}.run_ticks-44.py311.nbi", cache / f"{py.stem}.run_ticks-44.py311.1.nbc"]
    for f in files[1:]:
        f.write_bytes(b"cache")
    tickloop._mark_used(py)
    then = time.time() - age_s
    for f in files + [d / f".{py.stem}.used"]:
        os.utime(f, (then, then))
    return files


def test_another_versions_loop_and_cache_survive_a_new_generation(tmp_path):
    mine = _generation(tmp_path, "1" * 16)
    other = _generation(tmp_path, "2" * 16, age_s=3 * 86400)      # used three days ago
    tickloop._remove_stale(tmp_path, STEM, mine[0])
    assert all(f.exists() for f in mine + other)


def test_a_generation_unused_for_a_month_is_removed_with_its_cache(tmp_path):
    mine = _generation(tmp_path, "1" * 16)
    old = _generation(tmp_path, "3" * 16, age_s=40 * 86400)
    tickloop._remove_stale(tmp_path, STEM, mine[0])
    assert not any(f.exists() for f in old)
    assert not (tmp_path / f".{old[0].stem}.used").exists()
    assert all(f.exists() for f in mine)


def test_loading_a_generation_marks_it_used_without_touching_the_loop_file(tmp_path):
    py = _generation(tmp_path, "4" * 16, age_s=40 * 86400)[0]
    before = py.stat().st_mtime
    tickloop._mark_used(py)
    assert py.stat().st_mtime == before                 # numba's cache is keyed on it
    assert time.time() - tickloop._last_use(py) < 60
    tickloop._remove_stale(tmp_path, STEM, tmp_path / f"{STEM}_{'5' * 16}.py")
    assert py.exists()
