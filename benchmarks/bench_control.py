"""Microseconds the control socket's server takes per tick (``ControlServer.service``), the
share of the loop's 5 ms period it uses, in the situations a rig owner creates.

    python benchmarks/bench_control.py [--ticks N]

The loop runs lock-step against the simulated rig (firmware emulator over an in-process
cable); clients are socketpairs read between ticks (outside the timed region) or never read
at all (the stalled subscriber).  Cases: no client; a `tune watch` (10 Hz, 8 fields); a
full-rate subscriber of every field (`tune step`); the same never reading (its records are
dropped, counted); three clients sending bad requests as fast as the socket takes them.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.clock import VirtualClock  # noqa: E402
from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.control import ControlServer, _inline  # noqa: E402
from balancer_daemon.tuning import Tuning  # noqa: E402
from balancer_daemon.link import Link  # noqa: E402
from balancer_daemon.loop import ControlLoop  # noqa: E402
from balancer_daemon.runner import Runner  # noqa: E402
from balancer_daemon.sim.firmware import FirmwareEmulator  # noqa: E402
from balancer_daemon.sim.loopback import loopback_pair  # noqa: E402
from balancer_daemon.sim.rig import SimulatedRig  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"
WATCH = ["t", "state", "x_est", "y_est", "x_ref", "y_ref", "phi_x", "phi_y"]


def run_case(cfg, ticks: int, setup) -> dict:
    period = 1.0 / cfg.controller.rate_hz
    clock = VirtualClock(0.0)
    host, device = loopback_pair()
    rig = SimulatedRig(cfg, 0.01, 0.0, 0.0, 0.0, seed=1)
    fw = FirmwareEmulator(cfg, rig, send=device.write)
    link = Link.from_config(cfg.serial, "loop://rig", clock=clock, opener=lambda url, baud: host)
    loop = ControlLoop(cfg, None, t0=0.0)
    runner = Runner(loop, link, clock, period)
    server = ControlServer(runner, Tuning(cfg), spawn=_inline)
    fw.boot(0.0)
    readers, feeders = setup(server)
    times, cpu = [], []
    for k in range(ticks):
        t = k * period + 0.0005
        clock.sleep_until(t)
        fw.advance(t)
        rec = runner.tick(t)
        fw.receive(device.read_all(), t)
        t0, c0 = time.perf_counter(), time.thread_time()
        server.service(t, rec)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        for sock in readers:
            try:
                while sock.recv(1 << 20):
                    pass
            except BlockingIOError:
                pass
        for feed in feeders:
            feed()
    times.sort()
    cpu.sort()
    dropped = sum(c.sub.dropped_total for c in server.clients if c.sub is not None)
    return {"median_us": 1e6 * statistics.median(times), "p99_us": 1e6 * times[int(0.99 * len(times))],
            "max_us": 1e6 * times[-1], "requests": server.requests, "dropped": dropped,
            "cpu_p99_us": 1e6 * cpu[int(0.99 * len(cpu))], "cpu_max_us": 1e6 * cpu[-1],
            "share_pct": 100 * statistics.mean(cpu) / period}


def _client(server, subscribe=None):
    mine, theirs = socket.socketpair()
    server.add_client(theirs)
    mine.setblocking(False)
    if subscribe is not None:
        mine.sendall((json.dumps({"cmd": "subscribe", **subscribe}) + "\n").encode())
    return mine


def _keep(sock):
    """A feeder that does nothing but keep ``sock`` open (a client that never reads)."""
    return lambda: sock


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=4000)
    args = ap.parse_args()
    cfg = load_config(CONFIG)
    bad = b'{"cmd": "set", "values": {"kp": -1}}\n{oops\n' * 64

    def flood(server):
        socks = [_client(server) for _ in range(3)]

        def feed_one(s):
            def feed():
                try:
                    s.send(bad)
                except BlockingIOError:
                    pass
            return feed
        return socks, [feed_one(s) for s in socks]

    cases = {
        "no client": lambda s: ([], []),
        "watch (10 Hz, 8 fields)": lambda s: ([_client(s, {"rate_hz": 10, "fields": WATCH})], []),
        "full-rate subscriber, all fields": lambda s: ([_client(s, {"rate_hz": 200})], []),
        "full-rate subscriber that never reads": lambda s: ([], [_keep(_client(s, {"rate_hz": 200}))]),
        "3 clients flooding bad requests": flood,
    }
    print(f"ControlServer.service per tick, {args.ticks} ticks at {cfg.controller.rate_hz:g} Hz")
    print("wall-clock median/p99/max (a shared host preempts: see CPU), CPU p99/max, mean CPU "
          "share of the period")
    print(f"{'case':40}{'median':>8}{'p99':>8}{'max':>8}{'CPU p99':>9}{'CPU max':>9}{'share':>8}"
          f"{'requests':>10}{'dropped':>9}")
    for name, setup in cases.items():
        r = run_case(cfg, args.ticks, setup)
        print(f"{name:40}{r['median_us']:8.1f}{r['p99_us']:8.1f}{r['max_us']:8.0f}"
              f"{r['cpu_p99_us']:9.1f}{r['cpu_max_us']:9.0f}{r['share_pct']:7.2f}%"
              f"{r['requests']:10d}{r['dropped']:9d}   (us)")


if __name__ == "__main__":
    main()
