"""Time-parameterised references: min-jerk moves, holds, helices and the waypoint builder."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from flightcore.helix import Helix
from flightcore.legs import HelixLeg, Waypoint, from_waypoints
from flightcore.trajectory import (
    MIN_JERK_PEAK_OVER_MEAN,
    Hold,
    MinJerkLine,
    RefSample,
    Trajectory,
    min_jerk,
)

SPEED_M_S = 1.5
CIRCLE_SPEED_M_S = 1.0
RADIUS_M = 5.0
TURNS = 2.0
FD_STEP_S = 1e-5
FD_TOL = 1e-5
SAMPLES_PER_S = 200


def _mixed_trajectory() -> Trajectory:
    """Takeoff, hold, a diagonal climb, a helix (with approach), a hold on the helix end and a descent."""
    legs: list[Waypoint | HelixLeg] = [
        Waypoint((0.0, 0.0, 10.0), 5.0, SPEED_M_S, "takeoff"),
        Waypoint((10.0, -3.0, 12.0), 2.0, SPEED_M_S, "cruise +x"),
        HelixLeg((12.0, -3.0), RADIUS_M, TURNS, 14.0, CIRCLE_SPEED_M_S),
        Waypoint((17.0, -3.0, 14.0), 3.0, SPEED_M_S, "circle"),
        Waypoint((17.0, -3.0, 0.0), 0.0, SPEED_M_S, "land"),
    ]
    return from_waypoints((0.0, 0.0, 0.0), legs, yaw_rad=0.3)


def _arr(s: RefSample) -> np.ndarray:
    return np.array([*s.pos, *s.vel, *s.acc])


def test_min_jerk_endpoints_and_midpoint() -> None:
    assert min_jerk(0.0) == (0.0, 0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0, 0.0)
    assert min_jerk(-1.0) == (0.0, 0.0, 0.0)
    assert min_jerk(2.0) == (1.0, 0.0, 0.0)
    s, ds, dds = min_jerk(0.5)
    assert s == pytest.approx(0.5)
    assert ds == pytest.approx(MIN_JERK_PEAK_OVER_MEAN)
    assert dds == pytest.approx(0.0, abs=1e-12)
    # Interior formulas meet the end values continuously.
    for tau, end in ((1e-9, (0.0, 0.0, 0.0)), (1.0 - 1e-9, (1.0, 0.0, 0.0))):
        assert min_jerk(tau) == pytest.approx(end, abs=1e-6)


def test_min_jerk_line_endpoints() -> None:
    a, b = (1.0, 2.0, 3.0), (4.0, -2.0, 3.0)
    seg = MinJerkLine(2.0, 5.0, a, b, "m")
    assert seg.state(2.0) == (a, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert seg.state(7.0) == (b, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    p, v, _ = seg.state(4.5)
    assert p == pytest.approx((2.5, 0.0, 3.0))
    assert math.hypot(*v) == pytest.approx(seg.peak_speed_m_s)
    with pytest.raises(ValueError):
        MinJerkLine(0.0, 0.0, a, b)


def test_before_start_and_after_end() -> None:
    tr = _mixed_trajectory()
    before, after = tr.sample(-5.0), tr.sample(tr.t_end_s + 100.0)
    assert before.pos == (0.0, 0.0, 0.0) and before.stage == 0
    assert after.pos == pytest.approx((17.0, -3.0, 0.0))
    assert after.vel == (0.0, 0.0, 0.0) and after.acc == (0.0, 0.0, 0.0)
    assert after.stage == len(tr.stage_names) - 1
    assert tr.stage_at(-1.0) == 0 and tr.stage_at(1e9) == len(tr.stage_names) - 1
    assert after.yaw_rad == 0.3 and after.yaw_rate_rad_s == 0.0
    with pytest.raises(ValueError):
        tr.sample(math.nan)


def test_continuity_at_joins() -> None:
    tr = _mixed_trajectory()
    eps = 1e-7
    for prev, nxt in zip(tr.segments, tr.segments[1:], strict=False):
        t = nxt.t0_s
        for a, b in zip(prev.state(t), nxt.state(t), strict=True):
            assert a == pytest.approx(b, abs=1e-9)
        assert np.allclose(_arr(tr.sample(t - eps)), _arr(tr.sample(t + eps)), atol=1e-5)


def test_derivatives_match_finite_differences() -> None:
    tr = _mixed_trajectory()
    ts = np.arange(0.0, tr.t_end_s, 1.0 / 7.0) + 0.01
    h = FD_STEP_S
    for t in ts:
        lo, mid, hi = tr.sample(t - h), tr.sample(t), tr.sample(t + h)
        fd_vel = (np.array(hi.pos) - np.array(lo.pos)) / (2 * h)
        fd_acc = (np.array(hi.vel) - np.array(lo.vel)) / (2 * h)
        assert fd_vel == pytest.approx(mid.vel, abs=FD_TOL), t
        assert fd_acc == pytest.approx(mid.acc, abs=FD_TOL), t


def test_peak_speed_equals_commanded_speed() -> None:
    tr = from_waypoints((0.0, 0.0, 0.0), [Waypoint((3.0, -4.0, 0.0), 0.0, SPEED_M_S, "m")])
    assert tr.duration_s == pytest.approx(MIN_JERK_PEAK_OVER_MEAN * 5.0 / SPEED_M_S)
    ts = np.linspace(0.0, tr.duration_s, 2001)
    speeds = [math.hypot(*tr.sample(t).vel) for t in ts]
    assert max(speeds) == pytest.approx(SPEED_M_S, rel=1e-9)
    assert ts[int(np.argmax(speeds))] == pytest.approx(tr.duration_s / 2)


def test_waypoint_timeline_and_stages() -> None:
    legs = [Waypoint((0.0, 0.0, 10.0), 5.0, SPEED_M_S, "takeoff"),
            Waypoint((0.0, 0.0, 10.0), 2.0, SPEED_M_S, "takeoff"),
            Waypoint((10.0, 0.0, 10.0), 5.0, SPEED_M_S, "cruise +x")]
    tr = from_waypoints((0.0, 0.0, 0.0), legs)
    assert tr.stage_names == ["takeoff", "cruise +x"]
    iv = tr.stage_intervals()
    assert [n for n, _, _ in iv] == ["takeoff", "cruise +x"]
    assert [t for _, a, b in iv for t in (a, b)] == pytest.approx([0.0, 19.5, 19.5, 37.0])
    assert tr.stage_at(19.4) == 0 and tr.stage_at(19.5) == 1
    assert tr.stage_start_s("cruise +x") == pytest.approx(19.5)
    assert tr.stage_start_s("land") is None


def test_helix_radius_altitude_turns_and_speed() -> None:
    centre = (2.0, 1.0)
    tr = from_waypoints((2.0 + RADIUS_M, 1.0, 10.0),
                        [HelixLeg(centre, RADIUS_M, TURNS, 14.0, CIRCLE_SPEED_M_S, clockwise=True)])
    (helix,) = tr.segments
    assert isinstance(helix, Helix)
    ts = np.linspace(0.0, tr.duration_s, int(tr.duration_s * SAMPLES_PER_S))
    samples = [tr.sample(t) for t in ts]
    radii = [math.hypot(s.pos[0] - centre[0], s.pos[1] - centre[1]) for s in samples]
    assert radii == pytest.approx([RADIUS_M] * len(radii), abs=1e-9)
    z = [s.pos[2] for s in samples]
    assert z[0] == 10.0 and tr.end_pos_m[2] == 14.0
    assert all(b >= a - 1e-12 for a, b in zip(z, z[1:], strict=False))  # climbs monotonically
    angle = np.unwrap([math.atan2(s.pos[1] - centre[1], s.pos[0] - centre[0]) for s in samples])
    assert angle[-1] - angle[0] == pytest.approx(-2.0 * math.pi * TURNS, abs=1e-6)  # clockwise from above
    horiz = [math.hypot(*s.vel[:2]) for s in samples]
    assert max(horiz) == pytest.approx(CIRCLE_SPEED_M_S, rel=1e-9)
    assert helix.peak_tangential_speed_m_s == pytest.approx(CIRCLE_SPEED_M_S)
    assert samples[0].vel == (0.0, 0.0, 0.0) and tr.sample(tr.t_end_s).vel == (0.0, 0.0, 0.0)


def test_helix_approach_and_counter_clockwise() -> None:
    tr = from_waypoints((0.0, 0.0, 5.0), [HelixLeg((0.0, 0.0), 2.0, 0.25, 5.0, 0.5, clockwise=False)])
    first, helix = tr.segments
    assert isinstance(first, MinJerkLine) and first.b_m == pytest.approx((2.0, 0.0, 5.0))
    assert isinstance(helix, Helix) and helix.sweep_rad == pytest.approx(math.pi / 2)
    assert tr.end_pos_m == pytest.approx((0.0, 2.0, 5.0))


def test_trajectory_rejects_gaps_and_jumps() -> None:
    with pytest.raises(ValueError, match="does not follow"):
        Trajectory([Hold(0.0, 1.0, (0.0, 0.0, 0.0)), Hold(2.0, 1.0, (0.0, 0.0, 0.0))])
    with pytest.raises(ValueError, match="discontinuity"):
        Trajectory([Hold(0.0, 1.0, (0.0, 0.0, 0.0)), Hold(1.0, 1.0, (1.0, 0.0, 0.0))])
    with pytest.raises(ValueError):
        Trajectory([])
    with pytest.raises(ValueError):
        Waypoint((0.0, 0.0, 1.0), hold_s=-1.0)
    with pytest.raises(ValueError):
        Waypoint((0.0, 0.0, math.inf))


def test_sample_cost(capsys: pytest.CaptureFixture[str]) -> None:
    tr = _mixed_trajectory()
    n = 20000
    ts = [i * tr.t_end_s / n for i in range(n)]
    sample = tr.sample
    t0 = time.perf_counter()
    for t in ts:
        sample(t)
    us = (time.perf_counter() - t0) / n * 1e6
    with capsys.disabled():
        print(f"\nTrajectory.sample: {us:.2f} us per call (mixed min-jerk / hold / helix)")
