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
    try:
        with quiet_gc():
            assert not gc.isenabled()
            with quiet_gc():
                made.append([[] for _ in range(1000)])
            # inner: froze nothing (the count may drop: frozen objects can be freed meanwhile)
            assert not gc.isenabled() and gc.get_freeze_count() <= frozen
        assert gc.isenabled()
        assert gc.get_freeze_count() >= frozen + 1000                       # made is frozen
    finally:
        gc.unfreeze()                # the rest of this pytest worker's heap collects again


def test_a_slow_block_is_collected_before_the_freeze(monkeypatch):
    """Garbage cycles made in a block slower than COLLECT_AFTER_S (a compile) are
    collected, not frozen; a fast block's are frozen with the rest."""
    import weakref

    import logs.startup as st

    class Cycle:
        def __init__(self) -> None:
            self.me = self

    def survivors(slow: bool) -> int:
        monkeypatch.setattr(st, "COLLECT_AFTER_S", -1.0 if slow else 1e9)
        refs = []
        try:
            with st.quiet_gc():
                for _ in range(200):
                    refs.append(weakref.ref(Cycle()))    # unreachable at once, cyclic
            return sum(r() is not None for r in refs)
        finally:
            gc.unfreeze()
            gc.collect()

    assert survivors(slow=False) == 200      # frozen: never collected
    assert survivors(slow=True) == 0


def test_quiet_gc_restores_the_collector_when_the_block_raises():
    with pytest.raises(RuntimeError):
        with quiet_gc():
            raise RuntimeError("boom")
    assert gc.isenabled()
    gc.unfreeze()


def test_quiet_gc_leaves_a_disabled_collector_disabled():
    gc.disable()
    try:
        with quiet_gc():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()
