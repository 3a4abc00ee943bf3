"""``companion.mavlink_io.newest_frame_only``: a real-time companion that fell behind acts on its newest frame."""

from __future__ import annotations

from companion import mavlink_io as mio
from companion.mavlink_io import mavlink

AUTOPILOT, OTHER = 1, 7


def _msg(m: object, system: int) -> object:
    m.pack(mavlink.MAVLink(None, srcSystem=system, srcComponent=1))  # sets the header the source comes from
    return m


def _frame(ms: int, system: int = AUTOPILOT) -> object:
    return _msg(mavlink.MAVLink_system_time_message(0, ms), system)


def _attitude(ms: int) -> object:
    return _msg(mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), AUTOPILOT)


def _ours(m: object) -> bool:
    return m.get_srcSystem() == AUTOPILOT


def test_a_backlog_keeps_every_sample_and_only_the_last_frame_of_the_autopilot() -> None:
    batch = [_attitude(10), _frame(10), _attitude(20), _frame(20, OTHER), _frame(20), _attitude(30), _frame(30)]
    kept, dropped = mio.newest_frame_only(batch, _ours)
    assert dropped == 2
    assert kept == [batch[0], batch[2], batch[3], batch[5], batch[6]]  # samples in order, another's frame kept
    assert batch[6].behind_s == 0.02  # its delay counts from the oldest frame read with it


def test_one_frame_or_none_is_left_as_it_came() -> None:
    batch = [_attitude(10), _frame(10), _attitude(20)]
    assert mio.newest_frame_only(batch, _ours) == (batch, 0)
    assert mio.newest_frame_only([], _ours) == ([], 0)
