"""`uavtraffic evolve`: CMA-ES over the fast path, checkpoint/resume, Dask, dying workers."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import children_of

from traffic_algos.algorithms.params import FIFOParams, default_params, resolve_params
from traffic_algos.experiments.evolve import CHECKPOINT, EvolveConfig, to_params, to_unit

TINY = ["--algo", "fifo", "--scenario", "random,star", "--n", "16", "--duration", "40",
        "--popsize", "4", "--final-seeds", "2", "--seed", "5"]
SLOW = ["--algo", "cv", "--scenario", "random", "--n", "40", "--duration", "150",
        "--popsize", "6", "--final-seeds", "2", "--seed", "3"]


def _evolve(*args, check=True, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "evolve", *args], capture_output=True,
                       text=True, timeout=600, **kw)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def _history(out: Path) -> list[dict]:
    """The generation table without its wall-time column (the only machine-dependent one)."""
    with open(out / "generations.csv") as fh:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(fh)]


def _same_evolution(a: Path, b: Path) -> None:
    assert _history(a) == _history(b)
    assert (a / "params.json").read_text() == (b / "params.json").read_text()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ev"
    _evolve(*TINY, "--generations", "3", "--workers", "1", "--out", str(out))
    return out


def test_outputs_are_complete_and_loadable(reference):
    rows = _history(reference)
    assert [int(r["generation"]) for r in rows] == [1, 2, 3]
    assert [int(r["evaluations"]) for r in rows] == [4, 8, 12]
    assert all(float(r["best_so_far"]) >= float(r["best_fitness"]) - 1e-12 for r in rows)
    prov = json.loads((reference / "provenance.json").read_text())
    assert prov["budget"] == {"generations": 3, "popsize": 4, "evaluations": 12, "runs": 24}
    assert prov["finished"] and prov["final_selection"]["chosen"] in ("best_ever", "mean", "start")
    assert prov["commit"] and prov["wall_s"] > 0
    assert (reference / "fitness.png").stat().st_size > 1000
    params = resolve_params(reference)                      # --params DIR works
    assert isinstance(params, FIFOParams)
    # the chosen set is a point of the declared box, the default's fixed fields kept
    assert params.v0_m_s == FIFOParams().v0_m_s
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "sim", "--algo", "fifo", "--n", "8",
                        "--duration", "40", "--params", str(reference), "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["algo"] == "fifo"


def test_workers_2_gives_the_same_evolution(reference, tmp_path):
    _evolve(*TINY, "--generations", "3", "--workers", "2", "--out", str(tmp_path / "w2"))
    _same_evolution(reference, tmp_path / "w2")


def test_resume_continues_bit_for_bit(reference, tmp_path):
    out = tmp_path / "ev"
    _evolve(*TINY, "--generations", "1", "--workers", "1", "--out", str(out))
    _evolve("--resume", str(out), "--generations", "3", "--workers", "2")
    _same_evolution(reference, out)
    prov = json.loads((out / "provenance.json").read_text())
    assert [s["from_generation"] for s in prov["sessions"]] == [0, 1]
    assert all(s["commit"] == prov["commit"] for s in prov["sessions"])   # each session's code


def _rewrite_as_before_the_split(out: Path) -> None:
    """Re-pickle ``out``'s checkpoint the way the flat ``traffic_algos/`` of before the package
    split wrote it: its classes under the module ``traffic_algos.evolve``."""
    import pickle
    from traffic_algos.experiments import evolve as ev
    with open(out / CHECKPOINT, "rb") as fh:
        state = pickle.load(fh)
    classes = (ev.EvolveState, ev.EvolveConfig)
    sys.modules["traffic_algos.evolve"] = ev
    try:
        for cls in classes:
            cls.__module__ = "traffic_algos.evolve"
        data = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    finally:
        for cls in classes:
            cls.__module__ = ev.__name__
        del sys.modules["traffic_algos.evolve"]
    assert b"traffic_algos.evolve" in data and ev.__name__.encode() not in data
    (out / CHECKPOINT).write_bytes(data)


def test_checkpoint_from_before_the_package_split_resumes_bit_for_bit(reference, tmp_path):
    out = tmp_path / "ev"
    _evolve(*TINY, "--generations", "1", "--workers", "1", "--out", str(out))
    _rewrite_as_before_the_split(out)
    _evolve("--resume", str(out), "--generations", "3", "--workers", "1")
    _same_evolution(reference, out)


def _default_sigint() -> None:
    """SIGINT as at a terminal: a suite started in the background (``cmd &`` in a script)
    runs with SIGINT ignored, which its children inherit, and Python then raises no
    KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_evolve(*args) -> subprocess.Popen:
    """An evolution in the background, to be interrupted."""
    return subprocess.Popen([sys.executable, "-m", "uavtraffic", "evolve", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)


def _wait_rows(out: Path, rows: int, proc: subprocess.Popen, timeout_s: float = 300.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        f = out / "generations.csv"
        if f.exists() and len(f.read_text().splitlines()) - 1 >= rows:
            return
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.02)
    raise AssertionError("evolution made no progress")


def test_killed_run_resumes_to_the_uninterrupted_result(tmp_path):
    whole = tmp_path / "whole"
    _evolve(*SLOW, "--generations", "5", "--workers", "1", "--out", str(whole))
    out = tmp_path / "killed"
    proc = _start_evolve(*SLOW, "--generations", "5", "--workers", "1", "--out", str(out))
    _wait_rows(out, 2, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(_history(out)) < 5, "the run finished before it could be killed"
    assert not (out / "params.json").exists() or not json.loads(
        (out / "provenance.json").read_text())["finished"]
    _evolve("--resume", str(out), "--workers", "1")
    _same_evolution(whole, out)


def _is_pool_worker(pid: int) -> bool:
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def test_a_dying_worker_is_replaced_and_the_result_is_unchanged(tmp_path):
    whole = tmp_path / "whole"
    _evolve(*SLOW, "--generations", "4", "--workers", "1", "--out", str(whole))
    out = tmp_path / "dies"
    proc = _start_evolve(*SLOW, "--generations", "4", "--workers", "2", "--out", str(out))
    _wait_rows(out, 1, proc)
    workers = children_of(proc.pid, "spawn_main")
    assert workers, "no pool workers found"
    os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    _same_evolution(whole, out)


def test_workers_exit_when_the_evolution_is_killed(tmp_path):
    """SIGKILL of the parent (a scheduler's kill, not Ctrl-C) leaves no worker behind."""
    proc = _start_evolve(*SLOW, "--generations", "50", "--workers", "2", "--out", str(tmp_path / "k"))
    _wait_rows(tmp_path / "k", 1, proc)
    workers = children_of(proc.pid, "spawn_main")
    assert len(workers) == 2, workers
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    end = time.monotonic() + 30
    while any(_is_pool_worker(w) for w in workers):
        assert time.monotonic() < end, "orphaned pool workers still running"
        time.sleep(0.2)


def test_dask_local_cluster_gives_the_same_evolution(reference, tmp_path):
    import distributed   # part of the test extra: the Dask path is always tested

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        _evolve(*TINY, "--generations", "3", "--cluster", cluster.scheduler_address,
                "--out", str(tmp_path / "dask"))
    _same_evolution(reference, tmp_path / "dask")


CONVERGING = ["--algo", "cv", "--scenario", "random", "--n", "30", "--duration", "60",
              "--popsize", "6", "--seeds-per-eval", "2", "--final-seeds", "2", "--seed", "2"]


def test_converge_limit_goes_on_past_the_budget_until_the_median_f_converges(tmp_path):
    from traffic_algos.experiments.convergence import converged

    out = tmp_path / "conv"
    r = _evolve(*CONVERGING, "--generations", "20", "--converge-limit", "40", "--workers", "1",
                "--out", str(out))
    medians = [float(row["median_fitness"]) for row in _history(out)]
    first = next(g for g in range(20, 41) if converged(medians[:g]) or g == 40)
    assert len(medians) == first and 20 < first < 40     # past the budget, before the limit
    assert f"converged at generation {first}" in r.stderr
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["budget"]["generations"] == first and prov["finished"]
    assert prov["sessions"][-1]["converge_limit"] == 40
    from traffic_algos.experiments.evolve import load_checkpoint
    assert load_checkpoint(out).config.generations == first     # what it flew, not the 20
    # converged: neither a plain --resume nor a higher limit flies any more
    for more in ([], ["--converge-limit", "60"]):
        _evolve("--resume", str(out), *more, "--workers", "1")
        assert len(_history(out)) == first


def test_a_plain_resume_takes_up_the_limit_of_a_run_stopped_while_converging():
    from types import SimpleNamespace

    from uavtraffic.commands.evolve import _converge_limit
    cfg = SimpleNamespace(generations=20)

    def state(**last):
        return SimpleNamespace(config=cfg, sessions=[{"converge_limit": 40, **last}])

    assert _converge_limit(None, state()) == 40                        # killed: no end recorded
    assert _converge_limit(None, state(until_generation=25, interrupted=True)) == 40   # Ctrl-C
    assert _converge_limit(None, state(until_generation=27)) is None   # it had finished
    assert _converge_limit(60, state(until_generation=27)) == 60       # the flag always wins
    assert _converge_limit(None, SimpleNamespace(config=SimpleNamespace(generations=50),
                                                 sessions=[{"converge_limit": 40}])) is None
    assert _converge_limit(None, SimpleNamespace(config=cfg, sessions=[])) is None


def test_without_a_converge_limit_the_budget_is_the_end(tmp_path):
    out = tmp_path / "plain"
    _evolve(*CONVERGING, "--generations", "21", "--workers", "1", "--out", str(out))
    assert len(_history(out)) == 21


@pytest.mark.parametrize("args, message", [
    (["--algo", "cv", "--scenario", "random,nowhere"], "unknown scenario 'nowhere'"),
    (["--algo", "bogus", "--scenario", "random"], "unknown algorithm 'bogus'"),
    (["--scenario", "random"], "--algo is required"),
    (["--algo", "cv", "--scenario", "random", "--cluster", "tcp://127.0.0.1:9"],
     "cannot reach the Dask scheduler"),
    (["--algo", "cv", "--scenario", "random,star", "--mfp", "25,55,110"], "one MFP or one per scenario"),
    (["--algo", "cv", "--scenario", "random", "--generations", "9", "--converge-limit", "5"],
     "--converge-limit 5 is below --generations 9"),
    (["--algo", "cv", "--scenario", "random", "--max-collisions", "2", "--converge-limit", "200"],
     "--converge-limit judges the median F"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, args, message):
    r = _evolve(*args, "--out", str(tmp_path / "x"), check=False)
    assert r.returncode == 2
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Traceback" not in r.stderr


def test_resume_refuses_other_configurations_and_corrupt_checkpoints(reference, tmp_path):
    r = _evolve("--resume", str(reference), "--algo", "cv", check=False)
    assert r.returncode == 2 and "another configuration (differs in: algo)" in r.stderr
    r = _evolve(*TINY, "--generations", "3", "--out", str(reference), check=False)
    assert r.returncode == 2 and "already holds an evolution" in r.stderr
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / CHECKPOINT).write_bytes(b"\x80\x05not a pickle")
    r = _evolve("--resume", str(bad), "--generations", "9", check=False)
    assert r.returncode == 2 and "corrupt" in r.stderr and "Traceback" not in r.stderr
    assert (bad / CHECKPOINT).read_bytes() == b"\x80\x05not a pickle"   # left as it was
    r = _evolve("--resume", str(tmp_path / "none"), check=False)
    assert r.returncode == 2 and "holds no evolution checkpoint" in r.stderr


def test_unit_box_round_trip():
    cfg = EvolveConfig(algo="fifo", scenarios=("random",))
    x = to_unit(default_params("fifo"))
    assert ((0 <= x) & (x <= 1)).all()
    assert to_params(cfg, x) == default_params("fifo")


def test_interrupted_before_the_first_checkpoint_does_not_promise_a_resume(tmp_path):
    """Ctrl-C during generation 1 leaves no checkpoint: the message must not send the user to
    --resume (which would refuse), and the same command then starts afresh in that --out."""
    out = tmp_path / "early"
    long_gen = ["--algo", "cv", "--scenario", "random", "--n", "100", "--popsize", "40",
                "--generations", "2", "--workers", "2", "--out", str(out)]
    proc = _start_evolve(*long_gen)
    t0 = time.monotonic()
    while not children_of(proc.pid, "spawn_main"):   # generation 1 is being flown
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < 120, "no worker started"
        time.sleep(0.05)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert not (out / CHECKPOINT).exists(), "generation 1 finished before the interrupt"
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" not in err, err
    assert "nothing to resume" in err, err
    r = _evolve("--resume", str(out), check=False)
    assert r.returncode == 2 and "no evolution checkpoint" in r.stderr, r.stderr
    _evolve(*TINY, "--generations", "1", "--workers", "1", "--out", str(out))
    assert (out / CHECKPOINT).exists() and (out / "params.json").exists()
