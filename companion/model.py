"""The companion's own model of the vehicle and payload: its configuration, never the plant's truth.

Loaded from a vehicle file (``companion/vehicles/*.toml``, ``companion.vehicle``) over the tuning
(``companion/configs/*.toml``); a mismatch with the simulated plant is the normal case.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from companion.excitation import ExcitationParams
from companion.supervisor_params import SupervisorParams
from companion.swing import SwingParams
from companion.vehicle import load_vehicle
from flightcore.config import ScenarioError, build_dataclass, check_ranges, merge_tables, read_toml

CONFIG_PACKAGE = "companion.configs"


@dataclass(frozen=True)
class NominalModel:
    """Nominal vertical dynamics of UAV + payload as the companion believes them (SI units)."""

    uav_mass_kg: float = 2.2
    payload_mass_kg: float = 0.44
    stiffness_n_m: float = 15.0
    damping_n_s_m: float = 0.0
    rest_length_m: float = 0.20
    g_m_s2: float = 9.81
    air_density_kg_m3: float = 1.225
    uav_drag_cd_area_m2: float = 0.24
    """Cd * A of the UAV against vertical air motion."""
    payload_drag_cd_area_m2: float = 0.0236
    """Cd * A of the payload; their ratio splits an estimated gust force between the bodies."""
    thrust_max_n: float = 60.0
    """Full-scale thrust that ATTITUDE_TARGET's normalised thrust refers to."""

    @property
    def total_mass_kg(self) -> float:
        return self.uav_mass_kg + self.payload_mass_kg

    @property
    def sag_m(self) -> float:
        return self.payload_mass_kg * self.g_m_s2 / self.stiffness_n_m

    @property
    def drag_ratio(self) -> float:
        """beta = (Cd A)_payload / (Cd A)_UAV: the payload's share of a vertical gust force."""
        return self.payload_drag_cd_area_m2 / self.uav_drag_cd_area_m2

    @property
    def drag_k(self) -> tuple[float, float]:
        """k (N s^2/m^2) of the UAV's and the payload's vertical drag, F = -k v |v| in still air."""
        half_rho = 0.5 * self.air_density_kg_m3
        return half_rho * self.uav_drag_cd_area_m2, half_rho * self.payload_drag_cd_area_m2

    def scaled(self, mass: float = 1.0, stiffness: float = 1.0) -> NominalModel:
        """The model with its payload mass and stiffness multiplied (for mismatch studies)."""
        return dataclasses.replace(
            self, payload_mass_kg=self.payload_mass_kg * mass, stiffness_n_m=self.stiffness_n_m * stiffness
        )


@dataclass(frozen=True)
class ObserverParams:
    """The paper's reduced-dimension observer; gain by LQR duality, dual weights Q = diag(q_vel, q_pos), R."""

    q_vel: float = 1.0
    """Weight on the payload-velocity direction of the dual system (the one A12 sees)."""
    q_pos: float = 0.0
    r: float = 1e-4
    """Sets the bandwidth: 1e-4 puts the poles at about -18 +/- 19j rad/s for case 1."""


@dataclass(frozen=True)
class KalmanParams:
    """Kalman filter on [z, vz, z_p, vz_p, F_gust]: noise the filter assumes (1-sigma, SI units)."""

    pos_std_m: float = 0.02
    vel_std_m_s: float = 0.03
    accel_std_m_s2: float = 0.10
    uav_accel_psd: float = 0.05
    """Unmodelled UAV acceleration, white, (m/s^2)^2 / Hz."""
    payload_accel_psd: float = 0.5
    """Unmodelled payload acceleration (its own gust share is modelled), (m/s^2)^2 / Hz."""
    gust_force_psd: float = 20000.0
    """Driving intensity of the gust force on the UAV, N^2 / s."""
    gust_force_tau_s: float = 0.0
    """Correlation time of the gust force (first-order Gauss-Markov); 0 = random walk."""
    gust_force_omega_rad_s: float = 0.0
    """> 0: the gust force is a second-order (critically damped) process of this bandwidth instead, so the
    filter expects little gust power at the payload's spring frequency; gust_force_psd then drives its rate."""
    accel_bias_std_m_s2: float = 0.0
    """> 0: the IMU's vertical bias is the filter's last state, with this prior 1-sigma (m/s^2); unestimated, a
    0.02 m/s^2 bias left the UAV's estimated velocity ~8 mm/s off (docs/estimation.md). 0: no bias state."""
    accel_bias_psd: float = 1e-6
    """Random-walk intensity of that bias, (m/s^2)^2 / s (a MEMS bias drifts slowly)."""
    accel_first_order_hold: bool = False
    """Drive each prediction step with the line between consecutive IMU samples (both known when the later is
    used) instead of holding the earlier one, which lags the acceleration by half a sample (10 ms at 50 Hz)."""
    calm_gust_force_psd: float = 0.0
    """> 0: a second, calm filter with this gust-force intensity runs beside the first and gives the estimate
    in calm air (``PayloadKalman``); 0: one filter."""
    gust_detect_n: float = 0.3
    """Two filters: the washed-out gust force (N) of the fast filter at which the estimate is half each's."""
    gust_release_s: float = 2.0
    """Two filters: release time constant of the gust detector's envelope (s)."""
    gust_detect_ratio: float = 0.0
    """> 0: the half-weight force is at least this fraction of the envelope's recent peak (``GustGate``)."""
    gust_detect_memory_s: float = 20.0
    gust_washout_s: float = 5.0
    """Two filters: washout of the detector's force (its static part is model mismatch, not gust); it learns
    only from forces within ``gust_detect_n`` of its slow part, so that a strong gust does not linger in it."""
    gust_hold_weight: float = 0.5
    """Two filters: above this gust activity the calm filter is restarted from the fast one at every frame."""
    swing_in_detector: bool = True
    """Two filters: the tone the swing meter finds in the fast filter's force (a payload swing it has taken for
    a gust) is taken out of the gust detector's input, so that the calm filter, which reads that swing as the
    payload, takes over as soon as the gust is over (``companion.swing``)."""
    swing_resync_weight: float = 0.1
    """Two filters: at or below this gust activity, a tone in the fast filter's force restarts the fast filter
    from the calm one (the hidden error is the fast filter's; the next gust must not start from it)."""
    swing_resync_m: float = 0.005
    """... once the error it hides exceeds this (m): a millimetre's tone after the take-off is no reason."""
    swing: SwingParams = field(default_factory=SwingParams)
    """The swing meter on the fast filter's gust force (its figure also feeds the supervisor's ``swing``)."""
    max_gap_s: float = 2.0
    """A sample this much later (or earlier) than the filter's time restarts it: after a link gap or an autopilot
    reboot the old estimate is worth nothing, and a garbage timestamp must not freeze the filter."""
    init_payload_std_m: float = 0.3
    innovation_gate: float = 50.0
    """Normalised innovation squared above which a measurement set is counted as an outlier."""


@dataclass(frozen=True)
class LawParams:
    """Attenuation laws and the limits on their correction (m, m/s, m/s^2) and its rate (per second)."""

    gamma: float = 0.2
    """The paper's DE gain on the z setpoint (Table 2)."""
    damping_ratio: float = 0.7
    """Active damping the improved law gives the payload's spring mode."""
    track_omega_rad_s: float = 8.0
    """Bandwidth of the companion's own height-tracking loop in the acceleration target (0 = none)."""
    track_zeta: float = 0.7
    track_snr: float = 0.0
    """> 0: the height loop acts with weight E^2 / (E^2 + (track_snr x sigma)^2), E the peak envelope of the UAV's
    height error (m) and sigma the position noise the companion assumes (``kalman.pos_std_m``): the loop holds the
    UAV's height where the autopilot visibly cannot, and there what it gains outweighs the position noise it feeds
    to the payload; in calm air it stays out (0: always on). A ratio to the vehicle's own noise, not a gust level."""
    track_release_s: float = 2.0
    """Release time constant of the height error's envelope (s)."""
    reference_drag_feed_forward: bool = True
    """Feed both bodies' still-air drag at the reference's climb rate forward in the acceleration target, from the
    reference (noise-free, outside the noise gate), not from the estimated velocity: the autopilot has no drag
    model and lagged a 1.5 m/s climb by a few mm."""
    washout_s: float = 5.0
    """Time constant of the washout that keeps the static part of the force estimates out of the law."""
    confirmed_washout_s: float = 0.0
    """> 0: that washout's time constant once the identification knows the payload's mass
    (``ImprovedLaw.model_confirmed``): the static force is then the gust's slow part, not a mass error. 0: none."""
    force_filter_omega_rad_s: float = 15.0
    gate_force_n: float = 0.0
    """Noise gate of the improved law's estimate-driven terms: gust-force envelope (N) at which they act at half
    strength (0: no gate). For noisy telemetry, where the calm-air estimate is noise the law would pass on."""
    gate_release_s: float = 2.0
    """Release time constant of the gate's envelope (s)."""
    """Bandwidth of the filter that gives the gust-force estimate its derivatives."""
    ref_diff_step_s: float = 0.02
    """Step of the central differences that give the reference's jerk and snap."""
    max_dz_m: float = 0.5
    max_dvz_m_s: float = 1.5
    max_daz_m_s2: float = 5.0
    max_dz_rate_m_s: float = 2.0
    max_dvz_rate_m_s2: float = 20.0
    max_daz_rate_m_s3: float = 400.0


@dataclass(frozen=True)
class IdentifyParams:
    """Online identification of the payload (``companion.identify``) and how its result is used."""

    enabled: bool = True
    mass_rel_std: float = 0.15
    """Declared payload mass's relative 1-sigma uncertainty (the prior's weight)."""
    stiffness_rel_std: float = 0.15
    """Declared stiffness's relative 1-sigma uncertainty."""
    svf_rad_s: float = 15.0
    """Bandwidth of the state-variable filter (above the spring's frequency: 5.8 rad/s in case 1)."""
    mass_window_s: float = 10.0
    """Memory of the sums of N and a_z + g whose ratio is the payload's mass (used samples only)."""
    mass_settle_s: float = 1.0
    """Clean data after which the mass's relative uncertainty is the declared one; it falls as 1 / time."""
    forget_s: float = 30.0
    """Memory of the data (exponential forgetting); the prior is never forgotten."""
    settle_s: float = 1.0
    """Filter settling after a (re)start before samples count."""
    max_gap_s: float = 0.5
    gate_window_s: float = 0.2
    gate_rel_residual: float = 0.15
    """Samples are used while the equation's residual over the last ``gate_window_s`` stays below this fraction
    of the signal (a gust breaks the equation: residual about 1.4x the signal)..."""
    gate_hold_s: float = 1.5
    """... and has for this long (a gust's onset and tail are not used either)."""
    quiet_window_s: float = 1.0
    """Averaging of the pull's squared rate for the quiet test: the mass is also learnt while that rate stays at
    its own noise floor (within ``noise_floor_factor``) for ``gate_hold_s``, where the fit is not clean."""
    noise_floor_rise_s: float = 10.0
    noise_floor_factor: float = 3.0
    """A residual within this many times the lowest one lately (the telemetry's own noise) is clean too."""
    accel_noise_std_m_s2: float = 0.0
    """White noise (1-sigma per sample) of the IMU's vertical acceleration as the sensor profile declares it: its
    share of the spring's regression is taken off (0: noise-free telemetry, nothing to take off)."""
    min_residual_n_s2: float = 0.01
    """Residual floor (N/s^2): the noise level below which the fit is not weighted further."""
    min_ratio: float = 0.5
    max_ratio: float = 2.0
    """The identified mass and stiffness stay within these multiples of the declared ones."""
    apply_rel_change: float = 0.05
    """The estimator and law are rebuilt when the identified mass or stiffness moves this much (relative)."""
    apply_max_rel_std: float = 0.05
    """... once the mass's relative 1-sigma is below this (it is within a few seconds of calm data; a mass
    applied earlier, in the take-off's transient, moved the estimate it was meant to correct) ...
    """
    apply_max_stiffness_rel_std: float = 0.15
    """... and the stiffness's below this (the declared uncertainty: something has been learnt; with noisy
    telemetry the take-off alone pins it to ~12 %, and 0.05 kept a declaration 30 % soft until after the gust) ..."""
    apply_sigmas: float = 3.0
    """... and the move is this many of its 1-sigmas: a significant move, so that one the identification is
    unsure of, or the wandering of a converged one, is not re-applied again and again."""
    apply_sigmas_stiffer: float = 0.0
    """> 0: a stiffness move upwards needs only this many 1-sigmas. The law tolerates a spring modelled too stiff
    (declared 1.25x: at most 0.9x off's acceleration) but not one modelled too soft (0.77x: unstable in the gust,
    realistic sensors), so a stiffer fit is taken on less evidence than a softer one. 0: ``apply_sigmas``."""
    apply_max_gust_weight: float = 0.5
    """... and not while the Kalman filter reads a gust (its gust weight above this): a model applied then moves
    the gust's slow part, taken for the old model's static mismatch, into the spring (case 2 seed 0, declared
    0.81x / 1.08x: the stiffness applied at 63 s in the gust's tail rang the payload to 1.01x off's acceleration;
    deferred to the calm, 0.78x)."""
    hover_window_s: float = 0.3
    """The first frames (this long from the first one) give the payload's mass at once if the pull on the UAV
    holds still in them (a quasi-static hover: the pull over the specific force is the payload's mass); the law's
    correction waits for that look, and the companion starts on the mass found (``companion.pipeline``). 0: no
    look, the take-off is flown on the declared mass until the identification is sure of another."""
    hover_rel_std: float = 0.02
    """The hover look's relative 1-sigma when the pull holds perfectly still (its floor: the payload's slow
    motion with the take-off and its drag are not in the quotient); the pull's spread beyond the IMU's noise adds
    to it."""

    def __post_init__(self) -> None:
        check_ranges(self, positive=(
            "mass_rel_std", "stiffness_rel_std", "svf_rad_s", "mass_window_s", "mass_settle_s", "forget_s",
            "max_gap_s", "gate_window_s", "gate_rel_residual", "quiet_window_s", "noise_floor_rise_s",
            "noise_floor_factor", "hover_rel_std", "apply_max_gust_weight",
            "min_residual_n_s2", "min_ratio", "max_ratio", "apply_rel_change", "apply_max_rel_std", "apply_sigmas",
            "apply_max_stiffness_rel_std",
        ), non_negative=("settle_s", "gate_hold_s", "accel_noise_std_m_s2", "hover_window_s",
                         "apply_sigmas_stiffer"))
        if not self.min_ratio < 1.0 < self.max_ratio:
            raise ValueError(f"need min_ratio < 1 < max_ratio, got {self.min_ratio}, {self.max_ratio}")


AUTOPILOT_KINDS = ("smc", "arducopter")
PUBLISHED_PARAMS = ("PSC_POSZ_P", "PSC_VELZ_P", "PSC_ACCZ_P", "PSC_ACCZ_I", "PSC_JERK_Z", "WPNAV_ACCEL_Z")
"""The ``arducopter`` fields the autopilot publishes, read from it at connect over MAVLink
(``companion.session.AutopilotSession.autopilot_model``)."""


@dataclass(frozen=True)
class AutopilotModel:
    """What the companion knows of the autopilot its vehicle flies (the vehicle file's ``[autopilot]`` table): its
    kind and the published parameters of its vertical loops (ArduPilot's names and units, as its PARAM protocol
    gives them; over MAVLink the autopilot's own values replace the file's at connect).

    ``smc``: the paper's sliding-mode autopilot, which feeds the acceleration target straight into the thrust
    (``companion.laws.ImprovedLaw``). ``arducopter``: ArduCopter's GUIDED cascade, which shapes the target (jerk
    PSC_JERK_Z, acceleration WPNAV_ACCEL_Z) and reaches the thrust through position P, velocity P and the
    acceleration PID (``companion.laws_cascade.CascadeLaw``); the PSC_* and WPNAV_* fields are read for it only.
    """

    kind: str = "smc"
    PSC_POSZ_P: float = 1.0
    """Height P (1/s)."""
    PSC_VELZ_P: float = 5.0
    """Climb-rate P (1/s)."""
    PSC_ACCZ_P: float = 0.5
    """Vertical-acceleration PID, P (throttle x 1000 per cm/s/s: ArduPilot's 0.001 output scale)."""
    PSC_ACCZ_I: float = 1.0
    """Vertical-acceleration PID, I (throttle x 1000 per cm/s)."""
    PSC_JERK_Z: float = 5.0
    """Jerk limit of the target shaping (m/s/s/s)."""
    WPNAV_ACCEL_Z: float = 100.0
    """Acceleration limit of the target shaping (cm/s/s)."""

    def __post_init__(self) -> None:
        if self.kind not in AUTOPILOT_KINDS:
            raise ValueError(f"kind must be one of {', '.join(AUTOPILOT_KINDS)}, got {self.kind!r}")
        check_ranges(self, positive=("PSC_POSZ_P", "PSC_VELZ_P", "PSC_ACCZ_P", "PSC_JERK_Z", "WPNAV_ACCEL_Z"),
                     non_negative=("PSC_ACCZ_I",))


@dataclass(frozen=True)
class CompanionConfig:
    """Everything the companion runs with: the declared vehicle (``name``, ``model``, the identification's prior
    weights, ``autopilot``) and the tuning (``load_config``)."""

    name: str = "paper_case1"
    """The vehicle file's name."""
    sensors: str = "ideal"
    """The sensor profile assumed of the autopilot's streams."""
    model: NominalModel = field(default_factory=NominalModel)
    observer: ObserverParams = field(default_factory=ObserverParams)
    kalman: KalmanParams = field(default_factory=KalmanParams)
    law: LawParams = field(default_factory=LawParams)
    supervisor: SupervisorParams = field(default_factory=SupervisorParams)
    identify: IdentifyParams = field(default_factory=IdentifyParams)
    excitation: ExcitationParams = field(default_factory=ExcitationParams)
    autopilot: AutopilotModel = field(default_factory=AutopilotModel)


def load_config(
    vehicle: str | None,
    sensors: str | None = None,
    tuning: str | None = None,
    overrides: dict[str, Any] | None = None,
) -> CompanionConfig:
    """The companion's configuration: a vehicle file (``companion.vehicle``) over the tuning every vehicle shares.

    Layers, each over the one before: the dataclasses' defaults; ``sensors_<profile>.toml``, what the companion
    assumes of the streams' noise (``sensors``, else the vehicle's own profile); the tuning file ``tuning``
    (``companion/configs`` name or TOML path; it may not declare a vehicle); the vehicle's declared model, its
    uncertainty and its autopilot; then ``overrides`` (tables as in the files, for experiments).
    """
    veh, where = load_vehicle(vehicle)
    build_dataclass(NominalModel, veh.model, f"{where} [model]")
    build_dataclass(AutopilotModel, veh.autopilot, f"{where} [autopilot]")
    profile = sensors or veh.sensors
    data, _ = read_toml(CONFIG_PACKAGE, f"sensors_{profile}", "sensor assumption")
    if tuning:
        tuned, twhere = read_toml(CONFIG_PACKAGE, tuning, "companion tuning")
        vehicle_keys = sorted({"name", "model", "sensors", "autopilot"} & set(tuned))
        if vehicle_keys:
            raise ScenarioError(f"{twhere}: {', '.join(vehicle_keys)} belong(s) in a vehicle file, not in tuning")
        build_dataclass(CompanionConfig, tuned, twhere)
        data = merge_tables(data, tuned)
    declared = {
        "name": veh.name,
        "sensors": profile,
        "model": veh.model,
        "autopilot": veh.autopilot,
        "identify": {
            "mass_rel_std": veh.uncertainty.payload_mass_rel,
            "stiffness_rel_std": veh.uncertainty.stiffness_rel,
        },
    }
    data = merge_tables(data, declared)
    if overrides:
        data = merge_tables(data, overrides)
    return build_dataclass(CompanionConfig, data, where)
