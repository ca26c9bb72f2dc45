"""Parameter sets: JSON round trip, declared ranges, clear errors naming the field."""
import json

import numpy as np
import pytest

from traffic_algos.algorithms.params import (CVParams, FIFOParams, default_params, load_params,
                                             params_from_vector)


@pytest.mark.parametrize("algo", ["cv", "fifo"])
def test_json_round_trip(tmp_path, algo):
    p = default_params(algo)
    f = tmp_path / "p.json"
    p.save(f)
    assert load_params(f) == p
    assert json.loads(f.read_text())["algo"] == algo


def test_every_evolvable_field_has_a_range_containing_its_default():
    for cls in (CVParams, FIFOParams):
        lo, hi = cls.bounds()
        names = cls.evolvable()
        assert len(names) == len(lo) > 5
        x = np.array([getattr(cls(), n) for n in names])
        assert np.all(lo <= x) and np.all(x <= hi)
    assert "r_fifo_m" in FIFOParams.evolvable() and "r_fifo_m" not in CVParams.evolvable()
    assert "v0_m_s" not in CVParams.evolvable()


def _write(tmp_path, data) -> str:
    f = tmp_path / "p.json"
    f.write_text(json.dumps(data))
    return str(f)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(bogus=1.0), "unknown cv parameter 'bogus'"),
    (lambda d: d.pop("r0_m"), "missing cv parameter 'r0_m'"),
    (lambda d: d.update(r0_m=500.0), "'r0_m' = 500.0 is outside its range"),
    (lambda d: d.update(c_frict="lots"), "'c_frict' must be a number"),
    (lambda d: d.update(algo="fifo"), "missing fifo parameter"),
])
def test_bad_files_name_the_field(tmp_path, edit, message):
    d = default_params("cv").to_dict()
    edit(d)
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        load_params(_write(tmp_path, d), None)


def test_algo_mismatch_and_bad_json(tmp_path):
    with pytest.raises(ValueError, match="is for algorithm 'cv', not 'fifo'"):
        load_params(_write(tmp_path, default_params("cv").to_dict()), "fifo")
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_params(bad)
    with pytest.raises(ValueError, match="cannot read"):
        load_params(tmp_path / "missing.json")


def test_vector_round_trip_clips_to_ranges():
    lo, hi = FIFOParams.bounds()
    p = params_from_vector("fifo", hi + 10.0)
    assert p.r_fifo_m == hi[FIFOParams.evolvable().index("r_fifo_m")]
    q = params_from_vector("fifo", [getattr(FIFOParams(), n) for n in FIFOParams.evolvable()])
    assert q == FIFOParams()


@pytest.mark.parametrize("algo", ["cv", "fifo"])
def test_shipped_default_files_match_defaults(algo):
    from pathlib import Path

    import traffic_algos

    f = Path(traffic_algos.__file__).parent / "paramsets" / f"{algo}_default.json"
    assert load_params(f, algo) == default_params(algo)
