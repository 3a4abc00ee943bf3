"""The MAVLink parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET over ``sitl.mav.params``.

A read is answered on the asking link; a PARAM_SET (accepted or not) is answered with the parameter's value on
every link, as ArduPilot does. A value is checked against its range and against the other parameters before it
is applied; a change to the plant applies in flight (``Vehicle.replace_plant``), the others as the table says
(``changed`` is told of each accepted change, e.g. so the links follow their SRn_ stream rates). A vehicle
flying the ArduCopter-like autopilot has its parameters too (``sitl.mav.ac_params``), retuned in flight.

A PARAM_REQUEST_LIST queues the whole table at once on the asking link (in datagrams of at most 1200 bytes):
a PARAM_SET that arrives before or while a ground station reads the list is handled as soon as it arrives and
answered after the table, with the new value.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flightcore.wire import mavlink
from sitl.autopilots import retune
from sitl.mav import params as P
from sitl.mav.ac_params import synced, table_for
from sitl.mav.copter import Copter
from sitl.mav.links import Link


class ParamHandlers:
    """The parameter messages of one vehicle; ``notify`` sends a STATUSTEXT, ``broadcast`` queues on every link."""

    def __init__(
        self,
        copter: Copter,
        notify: Callable[[int, str], None],
        broadcast: Callable[[Any], None],
        changed: Callable[[P.ParamSpec], None] | None = None,
    ) -> None:
        self.copter = copter
        self.notify = notify
        self.broadcast = broadcast
        self.changed = changed or (lambda _spec: None)
        copter.params = synced(copter.params)
        self.specs, self.by_name = table_for(copter.params.scenario)
        """The table is fixed by the autopilot's kind, which no parameter changes."""

    def handlers(self) -> dict[str, Callable[[Link, Any], None]]:
        return {
            "PARAM_REQUEST_LIST": self.on_param_request_list,
            "PARAM_REQUEST_READ": self.on_param_request_read,
            "PARAM_SET": self.on_param_set,
        }

    def param_value(self, idx: int) -> Any:
        """PARAM_VALUE of the parameter at table index ``idx``."""
        spec = self.specs[idx]
        return mavlink.MAVLink_param_value_message(
            spec.name.encode(), self.copter.params.value(spec), spec.ptype, len(self.specs), idx
        )

    def on_param_request_list(self, link: Link, m: Any) -> None:
        for i in range(len(self.specs)):
            link.queue(self.param_value(i))

    def on_param_request_read(self, link: Link, m: Any) -> None:
        idx = m.param_index if m.param_index >= 0 else self.by_name.get(P.decode_id(m.param_id), -1)
        if 0 <= idx < len(self.specs):
            link.queue(self.param_value(idx))

    def on_param_set(self, link: Link, m: Any) -> None:
        name = P.decode_id(m.param_id)
        idx = self.by_name.get(name)
        if idx is None:
            self.notify(mavlink.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")
            return
        spec = self.specs[idx]
        value = float(m.param_value)
        problem = P.check(spec, value)
        c = self.copter
        if problem is None:
            new = c.params.with_value(spec, value)
            problem = P.inconsistency(new)
        if problem is None:
            try:
                if new.scenario.plant != c.params.scenario.plant:
                    c.vehicle.replace_plant(new.scenario.plant)
                if new.scenario.autopilot != c.params.scenario.autopilot:
                    retune(c.vehicle, new.scenario.autopilot)  # the running controller, from its next tick
                c.params = new
                self.changed(spec)
            except ValueError as exc:
                problem = f"{name}: {exc}"
        if problem is not None:
            self.notify(mavlink.MAV_SEVERITY_WARNING, problem)
        elif spec.when == P.AT_ARM and c.armed:
            self.notify(mavlink.MAV_SEVERITY_INFO, f"{name} applies at next arming")
        self.broadcast(self.param_value(idx))
