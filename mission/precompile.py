"""Compile and cache the numba kernels once, at set-up: ``python -m mission.precompile``.

The SITL's physics and autopilot and the companion's filters and identifier are numba kernels with
``cache=True``: the first process to call one compiles it (about 20 s of CPU for all of them) and writes the cache
beside the source. In a fresh clone every process started before a cache exists compiles them again, so the test
suite's first real-process tests would each pay those seconds, side by side. ``make`` runs this after installing:
two in-process flights (ideal and realistic sensors: the filter bank and the identifier) short enough to do
nothing but reach every kernel. A later source edit invalidates that kernel's cache, and numba recompiles it.
"""

from __future__ import annotations

import sys
import time

WARM_SCENARIO = "case1"
WARM_LAW = "improved"
WARM_SENSORS = ("ideal", "realistic")
WARM_DURATION_S = 2.0
"""Simulated seconds per flight: every kernel is called in the first frames."""


def compile_kernels() -> None:
    """Reach every kernel once (compiled, or loaded from the cache): the warm-up flights, the swing meter's fit
    and the truth record the SITL's MAVLink side reads. Also the tests' (``tests/conftest.py``) and the
    real-time bench's warm-up."""
    from companion import swing
    from mission.simulate import RunSpec, run_one
    from sitl.params import load_scenario
    from sitl.sim import Vehicle

    for sensors in WARM_SENSORS:
        run_one(RunSpec(WARM_SCENARIO, WARM_LAW, 0, sensors=sensors,
                        scenario_overrides={"duration_s": WARM_DURATION_S}))
    swing.warm_up()  # its window fills only after two payload periods
    Vehicle(load_scenario(WARM_SCENARIO)).truth()


def main() -> int:
    """Compile the kernels and say how long it took (CPU seconds)."""
    cpu0 = time.process_time()
    compile_kernels()
    print(f"numba kernels compiled and cached ({time.process_time() - cpu0:.1f} s CPU)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
