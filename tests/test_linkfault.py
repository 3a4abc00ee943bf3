"""``labtools.linkfault``: the fault model (pure, seeded) and the relay process over real loopback UDP."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, free_udp_port

from flightcore.wire.endpoint import Endpoint
from labtools.faultmodel import FaultModel, FaultParams, LinkFault, LinkFaultError, parse_spec
from labtools.linkfault import build_parser, faults_from_args, loopback_address
from mission.fly import child_env

N = 20_000
PERIOD_S = 0.01
"""Arrivals every 10 ms, the companion's frame rate."""


def _feed(params: FaultParams, seed: int | str = 1, n: int = N) -> tuple[FaultModel, list[list[tuple[float, bytes]]]]:
    m = FaultModel(params, seed)
    return m, [m(i * PERIOD_S, i.to_bytes(4, "big")) for i in range(n)]


def _runs_of_losses(out: list[list[tuple[float, bytes]]]) -> list[int]:
    runs, run = [], 0
    for o in out:
        if o:
            if run:
                runs.append(run)
            run = 0
        else:
            run += 1
    return runs + ([run] if run else [])


# ------------------------------------------------------------------ the model
def test_same_seed_same_faults_other_seed_other_faults() -> None:
    p = FaultParams(loss=0.1, jitter_ms=20, duplicate=0.05, reorder=0.05, burst_len=3)
    _, a = _feed(p, 7, 2000)
    _, b = _feed(p, 7, 2000)
    _, c = _feed(p, 8, 2000)
    assert a == b
    assert a != c


def test_no_faults_is_the_identity() -> None:
    m, out = _feed(FaultParams(), n=500)
    assert all(o == [(i * PERIOD_S, i.to_bytes(4, "big"))] for i, o in enumerate(out))
    assert m.counters.forwarded == 500 and m.counters.dropped == 0 and not FaultParams().active


@pytest.mark.parametrize("loss", [0.05, 0.1, 0.2])
def test_independent_loss_fraction(loss: float) -> None:
    m, out = _feed(FaultParams(loss=loss))
    dropped = sum(1 for o in out if not o)
    assert dropped == m.counters.dropped == N - m.counters.forwarded
    sd = (loss * (1 - loss) / N) ** 0.5
    assert abs(dropped / N - loss) < 4 * sd
    # independent: the mean run of losses is 1 / (1 - loss)
    runs = _runs_of_losses(out)
    assert len(runs) == m.counters.bursts and max(runs) == m.counters.longest_burst
    assert abs(sum(runs) / len(runs) - 1 / (1 - loss)) < 0.05


def test_common_random_numbers_lower_loss_drops_a_subset() -> None:
    _, lo = _feed(FaultParams(loss=0.05, jitter_ms=20), 3)
    _, hi = _feed(FaultParams(loss=0.2, jitter_ms=20), 3)
    lost_lo = {i for i, o in enumerate(lo) if not o}
    lost_hi = {i for i, o in enumerate(hi) if not o}
    assert lost_lo < lost_hi
    # the delays are drawn alike: a datagram only waits less for fewer predecessors (the FIFO)
    both = [(a[0][0], b[0][0]) for a, b in zip(lo, hi, strict=True) if a and b]
    assert all(b <= a for a, b in both)
    assert sum(1 for a, b in both if a == b) > 0.5 * len(both)


@pytest.mark.parametrize("burst_len", [3.0, 8.0])
def test_gilbert_elliott_bursts(burst_len: float) -> None:
    loss = 0.1
    m, out = _feed(FaultParams(loss=loss, burst_len=burst_len), 5, 4 * N)
    runs = _runs_of_losses(out)
    frac = sum(runs) / (4 * N)
    assert abs(frac - loss) < 0.25 * loss  # bursts make the fraction noisier than independent losses
    mean_run = sum(runs) / len(runs)
    assert abs(mean_run - burst_len) < 0.15 * burst_len
    assert m.counters.longest_burst > 3 * burst_len


def test_latency_and_jitter_bounds_keep_order() -> None:
    p = FaultParams(latency_ms=15, jitter_ms=20)
    _, out = _feed(p, 2, 5000)
    t = [i * PERIOD_S for i in range(5000)]
    delays = [o[0][0] - ti for o, ti in zip(out, t, strict=True)]
    assert min(delays) >= 0.015 - 1e-12 and max(delays) <= 0.035 + 1e-12
    assert max(delays) - min(delays) > 0.015  # the jitter spreads them
    releases = [o[0][0] for o in out]
    assert releases == sorted(releases)  # jitter alone never reorders: a FIFO link


def test_reorder_holds_datagrams_back_so_later_ones_overtake() -> None:
    n = 5000
    m, out = _feed(FaultParams(reorder=0.1, reorder_ms=25), 4, n)
    held = [round(o[0][0] - i * PERIOD_S, 9) for i, o in enumerate(out)]
    assert set(held) == {0.0, 0.025}
    assert sum(1 for h in held if h) == m.counters.reordered
    assert abs(m.counters.reordered / n - 0.1) < 0.02
    deliveries = sorted((rel, data) for o in out for rel, data in o)
    order = [int.from_bytes(d, "big") for _, d in deliveries]
    position = {k: i for i, k in enumerate(order)}
    overtaken = {k for k in range(n) if any(position[j] < position[k] for j in range(k + 1, min(n, k + 4)))}
    # a held datagram is overtaken by the next ones that were not held (they arrive 10 and 20 ms later)
    expect = {k for k in range(n) if held[k] and any(not held[j] for j in range(k + 1, min(n, k + 3)))}
    assert overtaken == expect and len(expect) > 0.8 * m.counters.reordered


def test_duplicates_come_as_a_second_copy_at_the_same_time() -> None:
    m, out = _feed(FaultParams(duplicate=0.2, loss=0.1), 6)
    twice = [o for o in out if len(o) == 2]
    assert len(twice) == m.counters.duplicated
    assert abs(len(twice) / m.counters.forwarded - 0.2) < 0.02
    assert all(a == b for a, b in twice)
    assert m.counters.forwarded + m.counters.dropped == m.counters.received == N


def test_faults_start_at_start_s() -> None:
    m, out = _feed(FaultParams(loss=0.5, latency_ms=5, start_s=10.0), 1, 2000)
    before = out[: int(10.0 / PERIOD_S)]
    assert all(o == [(i * PERIOD_S, i.to_bytes(4, "big"))] for i, o in enumerate(before))
    assert 0.4 < sum(1 for o in out[1000:] if not o) / 1000 < 0.6


def test_spec_parsing_and_validation() -> None:
    lf = parse_spec("loss=0.1,jitter_ms=20,seed=3,reverse.loss=0,forward.burst_len=4")
    assert lf == LinkFault(FaultParams(loss=0.1, jitter_ms=20, burst_len=4), FaultParams(jitter_ms=20), 3)
    assert parse_spec("none") == LinkFault()
    assert faults_from_args(build_parser().parse_args(lf.to_args())) == lf  # what fly passes the relay
    assert faults_from_args(build_parser().parse_args(["--loss", "0.2", "--reverse", "loss=0"])) == LinkFault(
        FaultParams(loss=0.2), FaultParams(), 0
    )
    for bad in ("loss=1", "loss=-0.1", "foo=1", "loss", "forward.seed=2", "burst_len=0.5", "jitter_ms=-1",
                "duplicate=2", "loss=0.9,burst_len=2", "loss=abc", "seed=1.5", "latency_ms=inf"):
        with pytest.raises(LinkFaultError):
            parse_spec(bad)


def test_loopback_only() -> None:
    assert loopback_address(Endpoint.parse("udpin:127.0.0.1:1"))[1] == "127.0.0.1"
    assert loopback_address(Endpoint.parse("udpout:localhost:1"))[1] == "127.0.0.1"
    assert loopback_address(Endpoint.parse("udpout:127.5.0.1:1"))[1] == "127.5.0.1"
    for host in ("0.0.0.0", "192.168.1.10", "example.com", "8.8.8.8"):
        with pytest.raises(LinkFaultError, match="loopback"):
            loopback_address(Endpoint.parse(f"udpin:{host}:1"))


# ------------------------------------------------------------------ the relay process
def _relay(*args: str) -> list[str]:
    return [sys.executable, "-m", "labtools.linkfault", *args]


def test_relay_usage_errors_exit_2() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        cases = [
            (["--listen", f"udpin:127.0.0.1:{port}"], "address already in use"),
            (["--listen", "udpin:0.0.0.0:14999"], "not a loopback address"),
            (["--to", "udpout:10.1.2.3:14541"], "not a loopback address"),
            (["--loss", "1.5"], "loss must be in [0, 1)"),
            (["--reverse", "bogus=1"], "unknown fault 'bogus'"),
        ]
        for args, msg in cases:
            r = subprocess.run(_relay(*args), cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=20)
            assert r.returncode == 2, (args, r.stderr)
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("linkfault: ") and msg in lines[0], (args, r.stderr)


def _recv_all(sock: socket.socket, quiet_s: float) -> list[tuple[bytes, tuple[str, int]]]:
    out = []
    sock.settimeout(quiet_s)
    while True:
        try:
            out.append(sock.recvfrom(2048))
        except TimeoutError:
            return out


def test_relay_process_both_ways(tmp_path: Path) -> None:
    """SITL side -> relay -> companion side and back, with loss forward and duplication + latency reverse."""
    sitl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    comp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sitl.bind(("127.0.0.1", 0))
    comp.bind(("127.0.0.1", 0))
    listen = free_udp_port()
    stats = tmp_path / "stats.json"
    p = subprocess.Popen(
        _relay("--listen", f"udpin:127.0.0.1:{listen}", "--to", f"udpout:127.0.0.1:{comp.getsockname()[1]}",
               "--seed", "4", "--forward", "loss=0.3", "--reverse", "duplicate=0.5,latency_ms=30",
               "--stats", str(stats)),
        cwd=ROOT, env=child_env(), stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert p.stderr is not None
        assert "linkfault: udpin:127.0.0.1" in p.stderr.readline()  # listening
        n = 200
        for i in range(n):
            sitl.sendto(b"tel %d" % i, ("127.0.0.1", listen))
            time.sleep(0.001)
        got = _recv_all(comp, 0.5)
        seq = [int(d.split()[1]) for d, _ in got]
        assert seq == sorted(seq) and len(set(seq)) == len(seq)
        assert 0.5 * n < len(seq) < 0.9 * n  # about 30 % lost
        relay_addr = got[0][1]
        assert all(a == relay_addr for _, a in got)  # one upstream socket for the one SITL peer
        # the companion replies to where it heard from; the replies reach the SITL's socket, from the listen port
        m = 100
        t0 = time.perf_counter()
        comp.sendto(b"cmd 0", relay_addr)
        sitl.settimeout(2.0)
        back = [sitl.recvfrom(2048)]
        assert time.perf_counter() - t0 >= 0.029  # latency_ms=30
        for i in range(1, m):
            comp.sendto(b"cmd %d" % i, relay_addr)
        back += _recv_all(sitl, 0.5)
        assert all(a == ("127.0.0.1", listen) for _, a in back)
        cmds = [int(d.split()[1]) for d, _ in back]
        assert set(cmds) == set(range(m))  # no loss backwards
        dups = len(cmds) - m
        assert 0.3 * m < dups < 0.7 * m
    finally:
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=10)
        sitl.close()
        comp.close()
    assert p.returncode == 0, err
    assert "forward: received 200" in err and "reverse: received 100" in err
    doc = json.loads(stats.read_text())
    fwd, rev = doc["forward"], doc["reverse"]
    assert fwd["received"] == n and fwd["forwarded"] == len(seq) and fwd["dropped"] == n - len(seq)
    assert rev["received"] == m and rev["dropped"] == 0 and rev["duplicated"] == dups
    assert fwd["params"]["loss"] == 0.3 and rev["params"]["latency_ms"] == 30 and doc["seed"] == 4


# ------------------------------------------------------------------ mission fly wiring (no processes)
def test_fly_puts_the_relay_between_sitl_and_companion(tmp_path: Path) -> None:
    from mission.fly import Flight, FlySpec, lockstep_timeout_for, relay_command, sitl_command

    lf = parse_spec("loss=0.1,jitter_ms=20,seed=3")
    spec = FlySpec("case1", "improved", 0, tmp_path, lockstep=True, link_fault=lf)
    fl = Flight(spec)
    cmd = relay_command(spec, 15000, 15001)
    assert cmd[1:3] == ["-m", "labtools.linkfault"]
    assert "udpin:127.0.0.1:15000" in cmd and "udpout:127.0.0.1:15001" in cmd
    assert faults_from_args(build_parser().parse_args(cmd[3:])) == lf
    s = sitl_command(spec, fl.sc, 15000)
    assert "udpout:127.0.0.1:15000" in s
    assert s[s.index("--lockstep-timeout-s") + 1] == f"{lockstep_timeout_for(lf):.6g}"
    assert 0.05 < lockstep_timeout_for(lf) < 0.5  # a loss costs a short stall, under the companion's stale limit
    assert fl.timeout_s > Flight(FlySpec("case1", "improved", 0, tmp_path, lockstep=True)).timeout_s
    # the user's own timeout wins; real time needs none
    own = FlySpec("case1", "off", 0, tmp_path, lockstep=True, link_fault=lf, sitl_args=("--lockstep-timeout-s", "2"))
    assert sitl_command(own, fl.sc, 1).count("--lockstep-timeout-s") == 1
    rt = FlySpec("case1", "off", 0, tmp_path, lockstep=False, link_fault=lf)
    assert "--lockstep-timeout-s" not in sitl_command(rt, fl.sc, 1)


def test_fly_cli_rejects_a_bad_link_fault() -> None:
    r = subprocess.run([sys.executable, "-m", "mission", "fly", "--link-fault", "loss=2", "--runs-dir", "/nonexistent"],
                       cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "loss must be in [0, 1)" in r.stderr
