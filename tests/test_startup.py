"""logs.startup.quiet_gc: no cyclic collection while a process loads, then the loaded
objects are frozen (left out of later collections); nested blocks leave that to the
outermost, and a block that raises still restores the collector."""
import gc

import pytest

from logs.startup import quiet_gc


def test_quiet_gc_pauses_then_freezes_and_nests():
    assert gc.isenabled()
    frozen = gc.get_freeze_count()
    made = []
    with quiet_gc():
        assert not gc.isenabled()
        with quiet_gc():
            made.append([[] for _ in range(1000)])
        assert not gc.isenabled() and gc.get_freeze_count() == frozen   # inner: nothing
    assert gc.isenabled()
    assert gc.get_freeze_count() >= frozen + 1000                       # made is frozen


def test_quiet_gc_restores_the_collector_when_the_block_raises():
    with pytest.raises(RuntimeError):
        with quiet_gc():
            raise RuntimeError("boom")
    assert gc.isenabled()


def test_quiet_gc_leaves_a_disabled_collector_disabled():
    gc.disable()
    try:
        with quiet_gc():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()
