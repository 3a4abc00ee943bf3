"""The simulator/MAVLink seam: frozen VehicleState and Truth records, and the pure pieces that read them
(GUIDED target validation, the land detector). Fast, in process, no sockets."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest
from conftest import ROOT

from flightcore.records import ZERO3, Target
from flightcore.wire import mavlink as M
from flightcore.wire.protocol import FORCE_SET, MASK_ACC, MASK_POS, MASK_POS_VEL, MASK_VEL, YAW_IGNORE
from sitl.mav.guided import (
    FENCE,
    JUMP,
    LIMIT,
    MALFORMED,
    NON_FINITE,
    Accepted,
    GuidedTarget,
    TargetKind,
    message_problem,
    resolve,
)
from sitl.mav.landing import LAND_DETECT_S, LandDetector, Landing
from sitl.mav.params import FlightConfig
from sitl.params import load_scenario
from sitl.plant import IPSI, IVZ, IX, IZ, IZP
from sitl.sim import Vehicle
from sitl.state import Truth, VehicleState

TICK_S = 0.002


def _state(
    t_s: float = 0.0,
    pos: tuple[float, float, float] = (0.0, 0.0, 10.0),
    vel: tuple[float, float, float] = ZERO3,
    yaw: float = 0.0,
    target: Target | None = None,
    target_vel: tuple[float, float, float] = ZERO3,
) -> VehicleState:
    tgt = target or Target(pos, target_vel, yaw_rad=yaw)
    return VehicleState(t_s, pos, vel, (0.0, 0.0, yaw), tgt, 0.0, tgt.pos_m, target_vel, ZERO3, (0.0, 0.0, yaw))


def _msg(frame: int, mask: int, pos=ZERO3, vel=ZERO3, acc=ZERO3, yaw: float = 0.0) -> GuidedTarget:
    return GuidedTarget(frame, mask, pos, vel, acc, yaw, 0.0)


# ------------------------------------------------------------------ the records
def test_vehicle_state_and_truth_are_frozen_records_of_the_plant() -> None:
    veh = Vehicle(load_scenario("case1"), seed=0)
    veh.set_target(Target((0.0, 0.0, 1.0), yaw_rad=0.2))
    for _ in range(50):
        veh.tick()
    st, tr = veh.state(), veh.truth()
    s = veh.plant.state
    assert st.t_s == veh.t_s and st.pos_m[2] == s[IZ] and st.vel_m_s[2] == s[IVZ] and st.yaw_rad == s[IPSI]
    assert st.pos_m[0] == s[IX] and st.target.pos_m == (0.0, 0.0, 1.0) and st.target_yaw_rad == 0.2
    assert isinstance(tr, Truth) and tr.zp_m == s[IZP] and tr.tension_n > 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        st.t_s = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        tr.zp_m = 1.0  # type: ignore[misc]


def test_vehicle_state_follows_ticks_and_new_targets() -> None:
    veh = Vehicle(load_scenario("case1"), seed=0)
    veh.set_target(Target((0.0, 0.0, 1.0), (0.0, 0.0, 0.5)))
    first = veh.state()
    assert veh.state() is first  # nothing changed: the same record
    veh.tick()
    moved = veh.state()
    assert moved.t_s == pytest.approx(first.t_s + TICK_S) and moved.target_pos_m[2] == pytest.approx(1.0 + 0.5 * TICK_S)
    veh.set_target(Target((3.0, 0.0, 1.0)))
    assert veh.state().target_pos_m == (3.0, 0.0, 1.0) and veh.state().target_vel_m_s == ZERO3


def test_mavlink_side_reads_only_the_records() -> None:
    """No module under sitl/mav indexes the plant state, imports its indices or reads autopilot internals (the
    scenario's ``scenario.autopilot.*`` parameters are a value, not the running autopilot)."""
    banned = re.compile(r"plant\.state|from sitl\.plant import|import sitl\.plant|(?<!scenario\.)autopilot\.")
    offenders = [
        f"{p.name}:{i}" for p in (ROOT / "sitl" / "mav").glob("*.py")
        for i, line in enumerate(p.read_text().splitlines(), 1) if banned.search(line)
    ]  # fmt: skip
    assert not offenders


# ------------------------------------------------------------------ GUIDED target validation
def test_message_problems_need_no_state() -> None:
    assert message_problem(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (1.0, 2.0, -3.0))) is None
    assert message_problem(_msg(M.MAV_FRAME_GLOBAL_INT, MASK_POS)) == MALFORMED
    assert message_problem(_msg(M.MAV_FRAME_LOCAL_NED, MASK_ACC | FORCE_SET)) == MALFORMED
    assert message_problem(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS | MASK_VEL)) == MALFORMED  # nothing used
    assert message_problem(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (math.nan, 0.0, 0.0))) == NON_FINITE
    assert message_problem(_msg(M.MAV_FRAME_LOCAL_NED, MASK_VEL, (math.nan, 0.0, 0.0), (1.0, 0.0, 0.0))) is None
    yaw_used = MASK_POS & ~YAW_IGNORE
    assert message_problem(_msg(M.MAV_FRAME_LOCAL_NED, yaw_used, yaw=math.inf)) == NON_FINITE


def test_resolve_turns_frames_into_world_targets() -> None:
    cfg = FlightConfig()
    here = _state(pos=(1.0, 1.0, 5.0), vel=(0.3, 0.0, 0.0), yaw=math.pi / 2)  # facing west (world y)
    res = resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (1.0, 2.0, -3.0)), here, cfg)
    assert isinstance(res, Accepted) and res.kind == TargetKind.POS
    assert res.target.pos_m == pytest.approx((1.0, -2.0, 3.0))
    res = resolve(_msg(M.MAV_FRAME_BODY_OFFSET_NED, MASK_POS, (2.0, 0.0, 0.0)), here, cfg)
    assert isinstance(res, Accepted) and res.target.pos_m == pytest.approx((1.0, 3.0, 5.0))
    res = resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_VEL, vel=(0.0, 1.0, 0.0)), here, cfg)
    assert isinstance(res, Accepted) and res.kind == TargetKind.VEL
    assert res.target.pos_m == (1.0, 1.0, 5.0) and res.target.vel_m_s == pytest.approx((0.0, -1.0, 0.0))
    res = resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_ACC, acc=(0.0, 0.0, -1.0)), here, cfg)
    assert isinstance(res, Accepted) and res.kind == TargetKind.ACC
    assert res.target.vel_m_s == (0.3, 0.0, 0.0) and res.target.acc_m_s2 == pytest.approx((0.0, 0.0, 1.0))
    res = resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS_VEL, (0.0, 0.0, -5.0), (1.0, 0.0, 0.0)), here, cfg)
    assert isinstance(res, Accepted) and res.kind == TargetKind.POS_VEL and res.target.vel_m_s == (1.0, 0.0, 0.0)


def test_resolve_keeps_the_held_heading_when_yaw_is_ignored() -> None:
    held = Target((0.0, 0.0, 10.0), yaw_rad=0.1, yaw_rate_rad_s=0.5)
    st = _state(t_s=2.0, target=held)
    res = resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (0.0, 0.0, -10.0)), st, FlightConfig())
    assert isinstance(res, Accepted) and res.target.yaw_rad == pytest.approx(1.1)
    res = resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS & ~YAW_IGNORE, (0.0, 0.0, -10.0), yaw=0.25), st, FlightConfig())
    assert isinstance(res, Accepted) and res.target.yaw_rad == pytest.approx(-0.25)


def test_resolve_refuses_limits_fence_and_jumps() -> None:
    cfg = FlightConfig()
    st = _state()
    assert resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_VEL, vel=(25.0, 0.0, 0.0)), st, cfg) == LIMIT
    assert resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_ACC, acc=(0.0, 30.0, 0.0)), st, cfg) == LIMIT
    assert resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (400.0, 0.0, -10.0)), st, cfg) == FENCE
    assert resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (0.0, 0.0, -150.0)), st, cfg) == FENCE
    assert resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (60.0, 0.0, -10.0)), st, cfg) == JUMP
    no_jump_limit = dataclasses.replace(cfg, target_jump_max_m=0.0)
    assert isinstance(resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (60.0, 0.0, -10.0)), st, no_jump_limit), Accepted)
    # the jump is measured from the held target, not from the vehicle
    far_target = _state(target=Target((55.0, 0.0, 10.0)))
    assert isinstance(resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_POS, (60.0, 0.0, -10.0)), far_target, cfg), Accepted)
    # velocity targets start from the vehicle: never fenced
    outside = _state(pos=(400.0, 0.0, 10.0), target=Target((400.0, 0.0, 10.0)))
    assert isinstance(resolve(_msg(M.MAV_FRAME_LOCAL_NED, MASK_VEL, vel=(1.0, 0.0, 0.0)), outside, cfg), Accepted)


# ------------------------------------------------------------------ the land detector
def _settle(det: LandDetector, st: VehicleState, seconds: float) -> list[int]:
    out = []
    for k in range(round(seconds / TICK_S) + 1):
        out.append(det.update(dataclasses.replace(st, t_s=st.t_s + k * TICK_S)))
    return out


def test_land_detector_waits_one_second_on_the_ground() -> None:
    det = LandDetector()
    ground = _state(t_s=5.0, pos=(0.0, 0.0, 0.01), vel=(0.0, 0.0, -0.05))
    seen = _settle(det, ground, LAND_DETECT_S)
    assert seen[0] == Landing.TOUCHDOWN and seen[-1] == Landing.LANDED
    assert set(seen[1:-1]) == {Landing.SETTLING}
    assert det.touchdown_t_s is None  # it reset itself
    assert det.update(ground) == Landing.TOUCHDOWN


def test_land_detector_hard_touchdown_and_what_keeps_it_airborne() -> None:
    det = LandDetector()
    assert det.update(_state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, -2.0))) == Landing.HARD_TOUCHDOWN
    for airborne in (
        _state(pos=(0.0, 0.0, 0.06)),  # above the ground
        _state(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.2)),  # climbing
        _state(pos=(0.0, 0.0, 0.0), target=Target((0.0, 0.0, 1.0))),  # target above the ground
        _state(pos=(0.0, 0.0, 0.0), target_vel=(0.0, 0.0, 0.1)),  # target going up
    ):
        det = LandDetector()
        det.update(_state(t_s=0.0, pos=(0.0, 0.0, 0.0)))
        assert det.update(dataclasses.replace(airborne, t_s=0.5)) == Landing.AIRBORNE
        assert det.touchdown_t_s is None
        # and the one-second wait starts again
        assert det.update(_state(t_s=1.2, pos=(0.0, 0.0, 0.0))) == Landing.TOUCHDOWN
        assert det.update(_state(t_s=2.1, pos=(0.0, 0.0, 0.0))) == Landing.SETTLING
