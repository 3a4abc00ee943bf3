"""The paper's autopilot under a lossy target stream: GUID_TIMEOUT stops and resumed targets do not flip it.

In process (``sitl.mav.copter.Copter``, case 1, sliding-mode autopilot): the five-stage mission's reference as a
companion's `off` targets at the 100 Hz frame rate, each lost when either of two Gilbert-Elliott chains (the
telemetry that prompts it, the target itself; 30 % loss in bursts of 5 frames each) is in its bad state, as
``labtools.linkfault`` loses datagrams both ways. The SITL stops the vehicle after every 0.2 s without a target,
then the next target asks for the mission's speed again. Before the attitude commands' acceleration was limited
(``sitl.autopilot.ATT_ACCEL_SHARE``) the lean command's swing flipped the vehicle on these seeds at 23.6 s and
23.8 s (``Crash: Disarming``); 2 of 16 seeds crashed that way, 4 of 16 within the mission.
"""

from __future__ import annotations

import random
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from flightcore.frames import world_to_ned
from flightcore.missionfile import load_mission
from flightcore.wire.protocol import MASK_POS_VEL_ACC_YAW
from sitl.mav.copter import Copter
from sitl.mav.guided import GuidedTarget
from sitl.mav.params import FlightConfig, ParamState
from sitl.params import load_scenario

LOSS = 0.3
BURST_FRAMES = 5.0
FLIGHT_S = 26.0
"""Simulated seconds flown: past both crashes."""
GUID_TIMEOUT_S = 0.2
"""What the companion sets (``--guid-timeout-s``)."""
ACCEPTED = M.MAV_RESULT_ACCEPTED


def _bursts(rng: random.Random) -> Iterator[bool]:
    """Whether each frame is lost: a two-state chain with mean burst ``BURST_FRAMES`` and loss ``LOSS``."""
    leave = 1.0 / BURST_FRAMES
    enter = LOSS * leave / (1.0 - LOSS)
    bad = False
    while True:
        bad = rng.random() >= leave if bad else rng.random() < enter
        yield bad


@pytest.mark.parametrize("seed", [4, 10])
def test_a_bursty_target_stream_does_not_flip_the_paper_autopilot(seed: int) -> None:
    texts: list[str] = []
    sc = load_scenario("case1")
    c = Copter(ParamState(sc, FlightConfig(guid_timeout_s=GUID_TIMEOUT_S)), 0, lambda _sev, t: texts.append(t))
    ref = load_mission(sc.mission).to_trajectory()
    rng = random.Random(seed)
    telemetry, targets = _bursts(rng), _bursts(rng)
    assert (c.set_mode(M.COPTER_MODE_GUIDED), c.arm(), c.request_takeoff(10.0)) == (ACCEPTED,) * 3
    now, t0 = 0, None
    while now < FLIGHT_S * 1e6 and c.crash_reason is None:
        if now % c.frame_us == 0 and c.flying:
            t0 = now if t0 is None else t0
            lost = (next(telemetry), next(targets))
            if not any(lost):
                s = ref.sample((now - t0) / 1e6)
                c.guided_target(GuidedTarget(M.MAV_FRAME_LOCAL_NED, MASK_POS_VEL_ACC_YAW, world_to_ned(*s.pos),
                                             world_to_ned(*s.vel), world_to_ned(*s.acc), 0.0, 0.0))
        c.step(now)
        now += c.tick_us
    stops = sum(t.startswith("Guided: no target") for t in texts)
    assert stops >= 5  # the stream did stall the vehicle, again and again
    assert c.crash_reason is None and c.armed, texts[-3:]
    st = c.vehicle.state()
    assert abs(st.pos_m[2] - 10.0) < 1.0  # still at the mission's height
