"""``flightcore.heap.freeze_heap``: what is alive at the call is out of the collector's reach afterwards."""

from __future__ import annotations

import gc

from flightcore.heap import freeze_heap


def test_objects_alive_at_the_freeze_are_not_walked_by_later_collections() -> None:
    before = [[]]
    before[0].append(before)  # a reference cycle: only the cyclic collector could free it
    try:
        frozen = freeze_heap()
        assert frozen >= 1
        assert not any(o is before for o in gc.get_objects())  # the permanent generation is not listed
        after = [[]]
        assert any(o is after for o in gc.get_objects())  # what comes later is collected as usual
    finally:
        gc.unfreeze()
    assert any(o is before for o in gc.get_objects())
