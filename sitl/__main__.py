"""``python -m sitl`` / ``payload-sitl``: the simulated ArduCopter with a payload, on MAVLink 2 over UDP.

Example: ``python -m sitl --scenario case1 --lockstep --out udpout:127.0.0.1:14540``. See ``docs/sitl.md``.
Exit status: 0 after a clean stop (SIGINT, SIGTERM or ``--duration-s``), 2 for a usage error (a host that does not
resolve, a key file open to others, a bad signing state file) or a port in use.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before anything imports pymavlink

import argparse  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
from types import FrameType  # noqa: E402

from flightcore.rotlog import DEFAULT_KEEP, DEFAULT_MAX_MB, LogCap  # noqa: E402
from flightcore.wire.endpoint import Endpoint, EndpointError  # noqa: E402
from flightcore.wire.signing import SigningKeyError, load_key  # noqa: E402
from flightcore.wire.signing_state import SigningStateError, default_state_path  # noqa: E402
from sitl.mav.links import PortInUseError  # noqa: E402
from sitl.mav.pacing import LOCKSTEP_DEAD_MAN_S  # noqa: E402
from sitl.mav.params import FlightConfig  # noqa: E402
from sitl.mav.server import ServerOptions, SitlServer  # noqa: E402
from sitl.params import ScenarioError, load_scenario  # noqa: E402

DEFAULT_OUTS = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")
DEFAULT_TRUTH_OUT = "udpout:127.0.0.1:14560"
EXIT_USAGE = 2
PROG = "payload-sitl"


def _endpoint(text: str) -> Endpoint:
    try:
        return Endpoint.parse(text)
    except EndpointError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _positive(text: str) -> float:
    v = float(text)
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def _at_least_one(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=PROG, description="Quadrotor-with-payload SITL speaking ArduCopter MAVLink."
    )
    ap.add_argument("--scenario", default="case1", help="scenario name (sitl/scenarios) or TOML path")
    ap.add_argument(
        "--sensors", choices=("ideal", "realistic"), help="sensor profile (default: the scenario's)"
    )
    ap.add_argument("--seed", type=int, default=0, help="run seed (gust and sensor noise)")
    clock = ap.add_mutually_exclusive_group()
    clock.add_argument("--speedup", type=_positive, default=1.0, help="simulation time per wall time")
    clock.add_argument(
        "--lockstep", action="store_true", help="advance a frame only when a client answers it"
    )
    ap.add_argument(
        "--lockstep-timeout-s",
        type=_positive,
        default=LOCKSTEP_DEAD_MAN_S,
        help="wall time without an answer before lockstep falls back to real time (the client is gone; "
        "until then simulated time waits, the frame repeated every second)",
    )
    ap.add_argument(
        "--out",
        type=_endpoint,
        action="append",
        metavar="udpout:HOST:PORT",
        help=f"send to this peer (repeatable; default {' and '.join(DEFAULT_OUTS)})",
    )
    ap.add_argument(
        "--listen",
        type=_endpoint,
        action="append",
        default=[],
        metavar="udpin:HOST:PORT",
        help="accept peers on this address (repeatable)",
    )
    ap.add_argument("--truth-log", metavar="PATH", help="CSV of the true state, one line per frame in flight")
    ap.add_argument("--log-max-mb", type=_positive, default=DEFAULT_MAX_MB,
                    help=f"truth log size at which it rotates to PATH.1, PATH.2 ... (default {DEFAULT_MAX_MB:g} MB)")
    ap.add_argument("--log-keep", type=_at_least_one, default=DEFAULT_KEEP,
                    help=f"truth log files kept in all, the current one included (default {DEFAULT_KEEP})")
    ap.add_argument("--truth-stream", action="store_true", help="also send the truth (DEBUG_VECT PLDTRU)")
    ap.add_argument(
        "--truth-out",
        type=_endpoint,
        default=None,
        metavar="udpout:HOST:PORT",
        help=f"where --truth-stream goes (default {DEFAULT_TRUTH_OUT})",
    )
    ap.add_argument("--tlog", metavar="PATH", help="MAVProxy-format log of all MAVLink traffic in and out")
    ap.add_argument("--duration-s", type=_positive, default=None, help="exit after this much simulation time")
    ap.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="MAVLink 2 signing key (64 hex digits, 32 bytes or a passphrase; mode 600): sign output, accept signed "
        "input only",
    )
    ap.add_argument(
        "--signing-state",
        metavar="FILE",
        default=None,
        help="with --signing-key: where the highest accepted signing timestamp is kept across restarts (default "
        "KEYFILE.sitl-timestamp, next to the key)",
    )
    ap.add_argument("--verbose", action="store_true", help="print STATUSTEXT and lockstep events on stderr")
    return ap


def options_from_args(args: argparse.Namespace) -> ServerOptions:
    outs = tuple(args.out) if args.out else tuple(Endpoint.parse(s) for s in DEFAULT_OUTS)
    for ep in outs:
        if ep.kind != "udpout":
            raise EndpointError(f"--out takes udpout:HOST:PORT, got {ep}")
    for ep in args.listen:
        if ep.kind != "udpin":
            raise EndpointError(f"--listen takes udpin:HOST:PORT, got {ep}")
    truth_out = None
    if args.truth_stream:
        truth_out = args.truth_out or Endpoint.parse(DEFAULT_TRUTH_OUT)
        if truth_out.kind != "udpout":
            raise EndpointError(f"--truth-out takes udpout:HOST:PORT, got {truth_out}")
    for option, eps in (("--out", outs), ("--listen", args.listen), ("--truth-out", (truth_out,) if truth_out else ())):
        for ep in eps:
            ep.resolve(option)  # a host that does not resolve: a usage error now, not a socket error later
    scenario = load_scenario(args.scenario, sensors=args.sensors)
    key = load_key(args.signing_key) if args.signing_key is not None else None
    state = None
    if key is not None:
        state = args.signing_state or str(default_state_path(args.signing_key, "sitl"))
    return ServerOptions(
        scenario=scenario,
        seed=args.seed,
        lockstep=args.lockstep,
        speedup=args.speedup,
        outs=outs,
        listens=tuple(args.listen),
        truth_log=args.truth_log,
        log_cap=LogCap(args.log_max_mb, args.log_keep),
        truth_out=truth_out,
        tlog=args.tlog,
        duration_s=args.duration_s,
        lockstep_timeout_s=args.lockstep_timeout_s,
        config=FlightConfig(),
        signing_key=key,
        signing_state=state,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        opts = options_from_args(args)
    except (EndpointError, ScenarioError, SigningKeyError, ValueError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    log = (lambda s: print(f"{PROG}: {s}", file=sys.stderr, flush=True)) if args.verbose else None
    try:
        server = SitlServer(opts, log)
    except SigningStateError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except PortInUseError as exc:
        print(f"{PROG}: {exc.strerror}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"{PROG}: cannot open a link or log: {exc}", file=sys.stderr)
        return EXIT_USAGE

    def _stop(signum: int, _frame: FrameType | None) -> None:
        server.stop = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    clock = "lockstep" if opts.lockstep else f"speedup {opts.speedup:g}"
    links = " ".join(str(e) for e in (*opts.outs, *opts.listens))
    signed = ", signed" if opts.signing_key is not None else ""
    print(
        f"{PROG}: {opts.scenario.name} ({opts.scenario.sensors.profile} sensors) seed {opts.seed}, {clock}, "
        f"links {links}{signed}",
        flush=True,
    )
    try:
        server.run()
    finally:
        server.close()
        print(f"{PROG}: {server.summary()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
