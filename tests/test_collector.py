"""The garbage collector's older generations run between frames (companion.collector)."""

from __future__ import annotations

import gc
import weakref

import pytest

from companion.collector import CollectorPacer


class _Node:
    def __init__(self) -> None:
        self.other: _Node | None = None


def _cycle() -> weakref.ref[_Node]:
    """A reference cycle no one holds; only the cyclic collector frees it."""
    a, b = _Node(), _Node()
    a.other, b.other = b, a
    gc.collect(0)  # move it out of generation 0 (CPython still collects that one itself)
    return weakref.ref(a)


def test_pacer_takes_over_the_older_generations_and_gives_them_back() -> None:
    before = gc.get_threshold()
    pacer = CollectorPacer(young_every=3, idle_s=1.0, full_every_s=60.0)
    pacer.start(now=0.0)
    try:
        assert pacer.active and gc.get_threshold()[0] == before[0]
        assert min(gc.get_threshold()[1:]) >= 1_000_000  # never by CPython's counts
        ref = _cycle()
        assert pacer.step(now=0.1, frame=True) is None
        assert pacer.step(now=0.2, frame=True) is None
        assert ref() is not None  # not collected inside the frames
        assert pacer.step(now=0.3, frame=True) == 1  # after the third frame
        assert ref() is None and pacer.young == 1
        ref = _cycle()
        assert pacer.step(now=0.5, frame=False) is None  # idle, but not for idle_s yet
        assert pacer.step(now=1.4, frame=False) == 1  # idle for 1.1 s
        assert ref() is None
        assert pacer.step(now=61.0, frame=True) == 2 and pacer.full == 1
    finally:
        pacer.stop()
    assert not pacer.active and gc.get_threshold() == before
    assert pacer.step(now=100.0, frame=True) is None  # stopped: does nothing


def test_two_pacers_restore_the_thresholds_when_the_last_stops() -> None:
    before = gc.get_threshold()
    a, b = CollectorPacer(), CollectorPacer()
    a.start(now=0.0)
    b.start(now=0.0)
    a.stop()
    assert gc.get_threshold() != before  # b still runs the older generations
    b.stop()
    a.stop()  # twice: nothing more
    assert gc.get_threshold() == before


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"young_every": 0}, "young_every"), ({"idle_s": float("nan")}, "idle_s"),
     ({"full_every_s": 0.0}, "full_every_s")],
)  # fmt: skip
def test_bad_pacer_settings_are_refused(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CollectorPacer(**kwargs)  # type: ignore[arg-type]
