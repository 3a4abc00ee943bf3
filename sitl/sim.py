"""In-process simulation: plant + gust + autopilot + sensors, stepped together, with an optional companion.

``Vehicle`` is the seam that the MAVLink process (``sitl.__main__``) and the in-process runner share: it
advances one autopilot period per ``tick()``, takes a ``Target`` and publishes ``Telemetry`` (what the sensors
measure) and a frozen ``VehicleState`` (the true vehicle and its held target, ``sitl.state``), the only record
the MAVLink side reads. Truth (the payload's state, ``Truth``) is available from ``Vehicle.truth()`` for scoring
and logging only.

``run`` flies a reference for a scenario and returns a ``SimLog`` of numpy arrays: with no companion the
autopilot tracks the reference directly (as if streamed at its own rate); with a companion, the companion sees
telemetry frames at ``scenario.sensors.telemetry_rate_hz`` and its targets are what the autopilot tracks.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from flightcore.records import Target, Telemetry
from sitl.autopilot import Autopilot, propagate_series
from sitl.autopilots import make_autopilot
from sitl.dryden import generate_gust
from sitl.params import PlantParams, Scenario
from sitl.plant import (
    IPHI,
    IPSI,
    ITHETA,
    IVX,
    IVY,
    IVZ,
    IVZP,
    IX,
    IY,
    IZ,
    IZP,
    Plant,
    hover_state,
    spring_tension,
    truth_series,
)
from sitl.sensors import SensorSuite
from sitl.state import Truth, VehicleState

STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "zp", "vx", "vy", "vz", "p", "q", "r", "vzp")
GUST_MARGIN_S = 1.0
SEED_STREAMS = {"gust": 0, "sensors": 1}


class Reference(Protocol):
    """A time-parameterised reference (``flightcore.trajectory.Trajectory``)."""

    def sample(self, t_s: float): ...  # -> RefSample(pos, vel, acc, yaw_rad, yaw_rate_rad_s, stage)


class Companion(Protocol):
    """Something that turns telemetry frames into GUIDED targets (``companion.pipeline``)."""

    def on_telemetry(self, tel: Telemetry) -> Target: ...

    def diagnostics(self) -> Mapping[str, float]: ...


def _stride(rate_hz: float, base_hz: float, what: str) -> int:
    n = base_hz / rate_hz
    if abs(n - round(n)) > 1e-9 or round(n) < 1:
        raise ValueError(f"{what} {rate_hz:g} Hz must divide the autopilot rate {base_hz:g} Hz")
    return round(n)


def _rows(rows: list) -> np.ndarray:
    """A logged column (floats, or tuples of one width) as a float array: through one flat iterator, which costs
    half of ``np.asarray`` on 25,000 tuples."""
    if not rows or not isinstance(rows[0], tuple):
        return np.asarray(rows, dtype=float)
    width = len(rows[0])
    flat = np.fromiter(itertools.chain.from_iterable(rows), dtype=float, count=len(rows) * width)
    return flat.reshape(len(rows), width)


def sub_seed(seed: int, stream: str) -> int:
    """An independent, reproducible seed for one random stream of a run."""
    return int(np.random.SeedSequence([seed, SEED_STREAMS[stream]]).generate_state(1)[0])


class Vehicle:
    """Plant, gust, autopilot and sensors of one run. Deterministic for a given scenario and seed."""

    def __init__(self, scenario: Scenario, seed: int = 0, gust_until_s: float | None = None) -> None:
        self.scenario = scenario
        pp = scenario.plant
        self.plant = Plant(pp, hover_state(pp, yaw_rad=scenario.initial_yaw_rad))
        self.autopilot = make_autopilot(scenario.autopilot, pp, self.plant.state)
        self.sensors = SensorSuite(scenario.sensors, pp.body.g_m_s2, sub_seed(seed, "sensors"))
        g = scenario.gust
        until = gust_until_s if gust_until_s is not None else max(scenario.duration_s, g.t_off_s + g.ramp_s)
        self.gust = generate_gust(g, until + GUST_MARGIN_S, sub_seed(seed, "gust"))
        self.dt_s = pp.dt_s
        self.tick_rate_hz = scenario.autopilot.rate_hz
        """``tick()``s per second of vehicle time (the autopilot's rate)."""
        self.n_sub = round(scenario.autopilot.rate_hz**-1 / self.dt_s)
        if abs(self.n_sub * self.dt_s * scenario.autopilot.rate_hz - 1.0) > 1e-9:
            raise ValueError("the physics step must divide the autopilot period")
        self.k_steps = 0
        self.u_cmd: tuple[float, float, float, float] = self.plant.u_act
        self.wind: tuple[float, float, float] = self.gust.wind_at(0.0)
        self._state: tuple[int, object, VehicleState] | None = None
        """``state()`` of (k_steps, held target): it changes only with a tick or a new target."""
        self.sensors.sample(0.0, self.plant.state, self._accel_now(), self.autopilot.last_thrust_n)

    @property
    def t_s(self) -> float:
        return self.k_steps * self.dt_s

    def replace_plant(self, plant_params: PlantParams) -> None:
        """Change the plant's parameters in flight (e.g. a PARAM_SET), keeping its state and time.

        The physics step cannot change in flight; the gust and autopilot keep their own parameters.
        """
        if plant_params.dt_s != self.dt_s:
            raise ValueError("the physics step cannot change in flight")
        state, u_act, slack = self.plant.state, self.plant.u_act, self.plant.slack_events
        self.plant = Plant(plant_params, state)
        self.plant.u_act, self.plant.slack_events = u_act, slack
        self.scenario = dataclasses.replace(self.scenario, plant=plant_params)

    def set_target(self, target: Target) -> None:
        """Track ``target`` from now on (GUIDED semantics: propagated until the next one)."""
        self.autopilot.set_target(target, self.t_s)

    def reset_attitude_command(self) -> None:
        """Re-seed the autopilot's attitude command filters at the current attitude (before a takeoff)."""
        self.autopilot.reset_attitude_filters(self.plant.state)

    def state(self) -> VehicleState:
        """The vehicle and its held target now, as a frozen record (world frame, z up)."""
        held = self.autopilot.held
        cached = self._state
        if cached is not None and cached[0] == self.k_steps and cached[1] is held:
            return cached[2]
        s = self.plant.state
        t = self.t_s
        pos, vel, acc = held.at(t)
        st = VehicleState(
            t,
            (s[IX], s[IY], s[IZ]),
            (s[IVX], s[IVY], s[IVZ]),
            (s[IPHI], s[ITHETA], s[IPSI]),
            held.target,
            held.t_set_s,
            pos,
            vel,
            (acc[0], acc[1], acc[2]),
            self.autopilot.last_att_cmd,
        )
        self._state = (self.k_steps, held, st)
        return st

    def acceleration(self) -> list[float]:
        """State derivative now (true accelerations), with the actuators and air as they are."""
        u = self.plant.u_act
        return self.plant.deriv(self.plant.state, *u, *self.wind)

    def _accel_now(self) -> tuple[float, float, float]:
        a = self.plant.accelerations(self.wind)
        return a[0], a[1], a[2]

    def tick(self) -> None:
        """Run the autopilot once, advance the physics by one autopilot period, then sample the sensors.

        The thrust sample is the command that acted over the period just flown, consistent with the
        acceleration the IMU measures at its end.
        """
        k, plant, ap = self.k_steps, self.plant, self.autopilot
        if type(ap) is Autopilot:  # the paper's autopilot: control step and physics in one compiled call
            self.wind = ap.tick_plant(plant, self.gust.table, k, self.n_sub)
            self.u_cmd = ap.last_u
        else:
            self.u_cmd = ap.update(k * self.dt_s, plant.state)
            self.wind = plant.advance(self.u_cmd, self.gust.table, k, self.n_sub)
        self.k_steps = k + self.n_sub
        t = self.k_steps * self.dt_s
        sensors = self.sensors
        if sensors.due(t):
            acc = None
            if sensors.accel_due(t):
                acc = self._accel_now()
            sensors.sample(t, plant.state, acc, self.autopilot.last_thrust_n)

    def telemetry(self) -> Telemetry:
        """What the autopilot publishes now."""
        return self.sensors.telemetry(self.t_s)

    def truth(self) -> Truth:
        """True payload and attachment state, for scoring only (never for the companion)."""
        s = self.plant.state
        tension = spring_tension(self.plant.c, s[IZ], s[IZP], s[IVZ], s[IVZP])
        return Truth(s[IZP], s[IVZP], self.plant.accelerations(self.wind)[6], tension)


@dataclass
class SimLog:
    """Arrays sampled at ``scenario.log_rate_hz``; keys documented in ``docs/model.md``.

    With a companion, ``frame_*`` and ``diag_*`` arrays are sampled at each telemetry frame instead: the
    companion's diagnostics beside the truth at the same instant.
    """

    scenario: Scenario
    seed: int
    arrays: dict[str, np.ndarray]
    meta: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def save(self, path: str | Path) -> None:
        np.savez_compressed(path, **self.arrays)


def run(
    scenario: Scenario,
    reference: Reference,
    seed: int = 0,
    companion: Companion | None = None,
    duration_s: float | None = None,
) -> SimLog:
    """Fly ``reference`` for ``duration_s`` (default: the scenario's) and log at the scenario's log rate."""
    wall0 = time.perf_counter()
    veh = Vehicle(scenario, seed)
    rate = scenario.autopilot.rate_hz
    n_log = _stride(scenario.log_rate_hz, rate, "log rate")
    n_tel = _stride(scenario.sensors.telemetry_rate_hz, rate, "telemetry rate")
    n_ticks = round((duration_s if duration_s is not None else scenario.duration_s) * rate)
    cols: dict[str, list] = {k: [] for k in ("t", "state", "u", "wind", "held", "t_set", "ref", "stage")}
    diag: dict[str, list[float]] = {}
    frame_t: list[float] = []
    frame_zp: list[float] = []
    ap, plant = veh.autopilot, veh.plant
    for k in range(n_ticks + 1):
        t = veh.t_s
        if companion is None:
            r = reference.sample(t)
            ap.set_target(Target(r.pos, r.vel, r.acc, r.yaw_rad, r.yaw_rate_rad_s), t)
        elif k % n_tel == 0:
            target = companion.on_telemetry(veh.telemetry())
            if target.is_finite():
                ap.set_target(target, t)
            frame_t.append(t)
            frame_zp.append(plant.state[IZP])
            for key, v in companion.diagnostics().items():
                diag.setdefault(key, []).append(v)
        if k % n_log == 0:
            # the raw record only; the truth (payload acceleration, tension) and the held target's propagation
            # are evaluated for all rows at once after the flight, by the same compiled functions
            r = reference.sample(t)
            cols["t"].append(t)
            cols["state"].append(plant.state)
            cols["u"].append(plant.u_act)
            cols["wind"].append(veh.wind)
            cols["held"].append(ap.held.flat)
            cols["t_set"].append(ap.held.t_set_s)
            cols["ref"].append((*r.pos, *r.vel, *r.acc))
            cols["stage"].append(r.stage)
        if k < n_ticks:
            veh.tick()
    arrays = {k: _rows(v) for k, v in cols.items()}
    arrays["stage"] = arrays["stage"].astype(int)
    arrays["target"] = propagate_series(arrays.pop("held"), arrays.pop("t_set"), arrays["t"])
    arrays["azp"], arrays["tension"] = truth_series(arrays["state"], arrays["u"], arrays["wind"], plant.c.as_tuple())
    if companion is not None:
        arrays["frame_t"] = np.asarray(frame_t, dtype=float)
        arrays["frame_zp"] = np.asarray(frame_zp, dtype=float)
        for key, v in diag.items():
            arrays[f"diag_{key}"] = np.asarray(v, dtype=float)
    wall = time.perf_counter() - wall0
    sim_s = n_ticks / rate
    meta = {"wall_s": wall, "sim_s": sim_s, "slack_events": float(veh.plant.slack_events)}
    meta["rtf"] = sim_s / wall if wall > 0 else math.inf
    return SimLog(scenario, seed, arrays, meta)
