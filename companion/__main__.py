"""``python -m companion`` / ``payload-companion``: the payload-attenuation daemon on a MAVLink autopilot.

Example: ``python -m companion udpin:0.0.0.0:14540 --mission five_stage.waypoints --attenuation improved``.
See ``docs/companion.md``. Exit status: 0 mission flown and landed (or stopped by SIGINT/SIGTERM), 1 internal
error, 2 usage error or bad mission/config (``file:line: reason``, nothing is flown; also a host that does not
resolve, a key file open to others, a bad signing state file), 3 link lost with
``--exit-on-link-loss``, 4 the autopilot refused GUIDED/arm/take-off or its streams, 5 flight ended after the pilot
took over (or the vehicle disarmed in flight).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before anything imports pymavlink

import argparse  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from dataclasses import replace  # noqa: E402
from types import FrameType  # noqa: E402

from companion.daemon import CompanionDaemon  # noqa: E402
from companion.failsafe import FailsafeParams  # noqa: E402
from companion.flight_state import EXIT_USAGE  # noqa: E402
from companion.flightlog import JsonlLog  # noqa: E402
from companion.mavlink_io import MavlinkLink  # noqa: E402
from companion.pipeline import ESTIMATORS, LAWS  # noqa: E402
from companion.plan import DEFAULT_ENDPOINT, DEFAULT_HANDOVER_M, DaemonOptions, build_plan  # noqa: E402
from companion.vehicle import SENSOR_PROFILES, shipped_vehicles  # noqa: E402
from flightcore.config import ScenarioError  # noqa: E402
from flightcore.missionfile import MissionError  # noqa: E402
from flightcore.rotlog import DEFAULT_KEEP, DEFAULT_MAX_MB, LogCap  # noqa: E402
from flightcore.wire.endpoint import Endpoint, EndpointError  # noqa: E402
from flightcore.wire.signing import SigningKeyError, load_key  # noqa: E402
from flightcore.wire.signing_state import SigningStateError, TimestampStore, default_state_path  # noqa: E402

PROG = "payload-companion"


def _positive(text: str) -> float:
    v = float(text)
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def _non_negative(text: str) -> float:
    v = float(text)
    if not math.isfinite(v) or v < 0.0:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return v


def _at_least_one(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    fs = FailsafeParams()
    ap = argparse.ArgumentParser(prog=PROG, description="Payload-attenuation companion for a MAVLink autopilot.")
    ap.add_argument(
        "endpoint",
        nargs="?",
        default=DEFAULT_ENDPOINT,
        help=f"udpin:HOST:PORT (listen) or udpout:HOST:PORT (send first); default {DEFAULT_ENDPOINT}",
    )
    ap.add_argument("--mission", default="five_stage.waypoints", help="QGC WPL 110 file (or a shipped name)")
    ap.add_argument("--attenuation", choices=LAWS, default="improved", help="attenuation law")
    ap.add_argument("--estimator", choices=ESTIMATORS, default=None, help="override the law's estimator")
    ap.add_argument("--vehicle", metavar="NAME|FILE", default=None,
                    help="vehicle file: the declared vehicle and payload (required; shipped: "
                    f"{', '.join(shipped_vehicles())})")
    ap.add_argument("--tuning", metavar="NAME|FILE", default=None,
                    help="tuning file over the shipped tuning (companion/configs; e.g. fast_gust_state)")
    ap.add_argument("--sensors", choices=SENSOR_PROFILES, default=None,
                    help="what the companion assumes of the streams' noise (default: the vehicle file's profile)")
    ap.add_argument("--rate-hz", type=_positive, default=None, help="telemetry rate (default: 100 ideal, 50 realistic)")
    ap.add_argument("--model-mass-scale", type=_positive, default=1.0, help="companion's payload mass x this")
    ap.add_argument("--model-stiffness-scale", type=_positive, default=1.0, help="companion's stiffness x this")
    ap.add_argument("--log", default=None, metavar="PATH", help="JSONL log of frames, estimates, targets, events")
    ap.add_argument("--log-max-mb", type=_positive, default=DEFAULT_MAX_MB,
                    help=f"log size at which it rotates to PATH.1, PATH.2 ... (default {DEFAULT_MAX_MB:g} MB)")
    ap.add_argument("--log-keep", type=_at_least_one, default=DEFAULT_KEEP,
                    help=f"log files kept in all, the current one included; the oldest goes (default {DEFAULT_KEEP})")
    ap.add_argument("--quiet", action="store_true", help="no status line or info messages")
    ap.add_argument("--exit-on-link-loss", action="store_true", help="exit 3 when the autopilot goes silent/reboots")
    ap.add_argument(
        "--takeoff-handover-m",
        type=_non_negative,
        default=DEFAULT_HANDOVER_M,
        help="reference height above home at which the companion takes over from the autopilot's take-off",
    )
    ap.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="MAVLink 2 signing key (64 hex digits, 32 bytes or a passphrase; mode 600): sign all we send, accept "
        "only signed",
    )
    ap.add_argument(
        "--signing-state",
        metavar="FILE",
        default=None,
        help="with --signing-key: where the highest accepted signing timestamp is kept across restarts (default "
        "KEYFILE.companion-timestamp, next to the key)",
    )
    ap.add_argument("--system-id", type=int, default=1, help="our MAVLink system id")
    ap.add_argument("--component-id", type=int, default=191, help="our MAVLink component id (onboard computer)")
    ap.add_argument("--stale-s", type=_positive, default=fs.stale_s, help="position age that counts as stale")
    ap.add_argument("--heartbeat-timeout-s", type=_positive, default=fs.heartbeat_timeout_s,
                    help="link loss after this long without a HEARTBEAT (wall; in lockstep: autopilot time)")
    ap.add_argument("--lockstep-dead-man-s", type=_positive, default=fs.lockstep_dead_man_s,
                    help="in lockstep, link loss after this much wall time without a HEARTBEAT anyway")
    ap.add_argument("--link-wait-s", type=_positive, default=fs.link_wait_s,
                    help="without --exit-on-link-loss: wait at most this long for a lost autopilot, then exit 3 "
                         "(default: for ever)")
    ap.add_argument("--guid-timeout-s", type=float, default=fs.guid_timeout_s,
                    help="GUID_TIMEOUT to set on the autopilot for the flight (0: leave it)")
    ap.add_argument("--autopilot-land-s", type=float, default=fs.autopilot_land_s,
                    help="PLD_FS_GUID_TIME to set: the SITL lands after this long without targets (0: leave it)")
    ap.add_argument("--nis-limit", type=_positive, default=fs.nis_limit, help="windowed median NIS divergence bound")
    ap.add_argument("--zp-bound-m", type=_positive, default=fs.zp_bound_m, help="payload-estimate divergence bound")
    ap.add_argument("--resume", action="store_true",
                    help="fly the mission again after an interrupted flight of this log (else exit 4 on the ground)")
    ap.add_argument("--foreign-target-m", type=float, default=fs.foreign_target_m,
                    help="a target the autopilot holds this far from ours is another commander's (0: no check)")
    ap.add_argument("--on-foreign-target", choices=("land", "hold"), default=fs.foreign_action,
                    help="another commander seen: land now, or hold and land at the land time (then exit 6)")
    return ap


def options_from_args(a: argparse.Namespace) -> DaemonOptions:
    Endpoint.parse(a.endpoint).resolve("ENDPOINT")  # a host that does not resolve: exit 2 now, not a silent wait
    fs = replace(
        FailsafeParams(),
        stale_s=a.stale_s,
        heartbeat_timeout_s=a.heartbeat_timeout_s,
        lockstep_dead_man_s=a.lockstep_dead_man_s,
        link_wait_s=a.link_wait_s,
        guid_timeout_s=a.guid_timeout_s,
        autopilot_land_s=a.autopilot_land_s,
        nis_limit=a.nis_limit,
        zp_bound_m=a.zp_bound_m,
        foreign_target_m=a.foreign_target_m,
        foreign_action=a.on_foreign_target,
    )
    return DaemonOptions(
        endpoint=a.endpoint,
        mission=a.mission,
        attenuation=a.attenuation,
        estimator=a.estimator,
        vehicle=a.vehicle,
        tuning=a.tuning,
        sensors=a.sensors,
        rate_hz=a.rate_hz,
        model_mass_scale=a.model_mass_scale,
        model_stiffness_scale=a.model_stiffness_scale,
        log_path=a.log,
        log_cap=LogCap(a.log_max_mb, a.log_keep),
        quiet=a.quiet,
        exit_on_link_loss=a.exit_on_link_loss,
        takeoff_handover_m=a.takeoff_handover_m,
        system_id=a.system_id,
        component_id=a.component_id,
        failsafe=fs,
        resume=a.resume,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        key = load_key(args.signing_key) if args.signing_key is not None else None
        opts = options_from_args(args)
        plan = build_plan(opts)
    except (EndpointError, MissionError, ScenarioError, SigningKeyError, ValueError, OSError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    state = None
    if key is not None:
        state = TimestampStore(args.signing_state or default_state_path(args.signing_key, "companion"), key,
                               "--signing-state")
    try:
        link = MavlinkLink(Endpoint.parse(opts.endpoint), opts.system_id, opts.component_id, key, state)
    except (EndpointError, SigningStateError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"{PROG}: cannot open {opts.endpoint}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        log = JsonlLog(opts.log_path, opts.log_cap)
    except OSError as exc:
        link.close()
        print(f"{PROG}: cannot write the log {opts.log_path}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    daemon = CompanionDaemon(opts, plan, link, log)

    def _stop(signum: int, _frame: FrameType | None) -> None:
        daemon.stop_requested = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    try:
        return daemon.run()
    finally:
        link.close()
        if link.verifier is not None:
            print(f"{PROG}: {link.verifier.summary()}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
