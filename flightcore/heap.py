"""Keep Python's cyclic garbage collector from stalling a real-time loop.

A process that has imported numpy, scipy, numba and pymavlink holds about 160 000 objects that live as long as it
does; a full collection walks them all: about 300 ms on this machine (``gc.collect()`` after importing
``companion.daemon``), and the interpreter runs one whenever the objects kept since the last one reach a quarter
of them. In a flight that is a stall of the companion or the SITL in the air: at ``--speedup 4`` it is more than
GUID_TIMEOUT's 0.2 s of simulated time. ``freeze_heap`` moves everything alive at the call into the collector's
permanent generation (``gc.freeze``), so later collections walk only what the flight itself allocates (0.3 ms for
20 000 fresh objects after it). Call it once the process has loaded what it flies with.
"""

from __future__ import annotations

import gc


def freeze_heap() -> int:
    """Collect once, then exempt every surviving object from later collections; returns how many were frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
