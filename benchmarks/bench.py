"""One table of the figures that matter (``make bench``): cost, latency, speed, control.

    python benchmarks/bench.py [--realtime-s 10] [--quick]

Rows:
  * loop cost per tick: ``ControlLoop.step`` alone (median, p99; bench_loop's plant);
  * frame-to-command latency over the pty in real time, wire emulation OFF (the host's own
    part), measured by the rig (BALL sent -> the SERVO answering it arrived): p50, p99,
    max, frames unanswered, deadline misses (timeout ticks late by > 1 ms); scheduled as
    the systemd unit runs the daemon (SCHED_FIFO, where permitted: ``--latency-fifo``);
  * decoder frames/s (BALL frames through ``FrameDecoder.feed``);
  * lock-step real-time factor (circle, 10 s, best of 3);
  * closed-loop metrics in lock-step and in real time, wire emulation ON (115200 baud).
Each row names its target where the project has one; nothing here is asserted.
The host is shared: the load average is printed with the table.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_latency import fifo_scheduling  # noqa: E402

from balancer_daemon import cpu_latency  # noqa: E402
from bench_loop import run as run_loop  # noqa: E402

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.simulation import run_lockstep, run_realtime, score  # noqa: E402
from balancer_daemon.trajectories import Circle  # noqa: E402
from firmware_protocol import Ball, FrameDecoder, encode  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"
#: The latency run (daemon loop and rig) is scheduled as the systemd unit runs the daemon:
#: SCHED_FIFO at this priority where permitted (the row says what it got).
LATENCY_FIFO_PRIORITY = 10
ROWS: list[tuple[str, str, str, str]] = []


def row(name: str, value, target: str = "", ok: bool | None = None) -> None:
    if value is None:
        shown = "n/a"
    elif isinstance(value, float):
        shown = f"{value:.4g}"
    else:
        shown = str(value)
    verdict = "" if ok is None else ("MET" if ok else "MISSED")
    ROWS.append((name, shown, target, verdict))


def scheduling() -> str:
    try:
        policy = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO",
                  os.SCHED_RR: "SCHED_RR"}.get(os.sched_getscheduler(0), "?")
        return f"{policy} priority {os.sched_getparam(0).sched_priority}"
    except (AttributeError, OSError):
        return "?"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "?"
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"load average {load}, scheduling {scheduling()}")


def loop_cost(cfg) -> None:
    best = None
    for _ in range(3):
        _loop, costs = run_loop(cfg, Circle(0.02, 3.0), 20000)
        steady = sorted(costs[200:])
        med, p99 = statistics.median(steady) / 1e3, steady[int(0.99 * len(steady))] / 1e3
        if best is None or med < best[0]:
            best = (med, p99)
    row("loop cost per tick, median, us", best[0])
    row("loop cost per tick, p99, us", best[1])


def decoder_rate() -> None:
    frames = b"".join(encode(Ball(i * 5000, 0.001, -0.002, True, 16), seq=i & 0xFFFF)
                      for i in range(20000))
    best = 0.0
    for _ in range(3):
        dec = FrameDecoder()
        t0 = time.perf_counter()
        n = len(dec.feed(frames))
        best = max(best, n / (time.perf_counter() - t0))
    row("decoder BALL frames/s", best)


def lockstep_speed(cfg) -> None:
    best = max(run_lockstep(cfg, "circle", duration_s=10.0).realtime_factor for _ in range(3))
    row("lock-step real-time factor (circle 10 s)", best, ">= 100", best >= 100)


def closed_loop(cfg, mode: str, realtime_s: float) -> None:
    runs = {}
    for name in ("step", "hold", "circle"):
        if mode == "lockstep":
            result = run_lockstep(cfg, name)
        else:
            result = run_realtime(cfg, name, duration_s=max(realtime_s, 4.0) if name != "circle"
                                  else max(realtime_s, 7.0))
        runs[name] = score(cfg, name, result)
    s, h, c = runs["step"], runs["hold"], runs["circle"]
    st = s["settling_time_s"]
    row(f"{mode}: step settling, s", st, "<= 0.6", st is not None and st <= 0.6)
    row(f"{mode}: step overshoot, %", s["overshoot_pct"], "<= 3", s["overshoot_pct"] <= 3)
    row(f"{mode}: hold steady-state RMS, mm", h["steady_state_rms_mm"], "<= 0.4",
        h["steady_state_rms_mm"] <= 0.4)
    row(f"{mode}: circle tracking RMS, mm", c["tracking_rms_mm"], "<= 1.5", c["tracking_rms_mm"] <= 1.5)
    lost = any(m["ball_lost"] for m in runs.values())
    row(f"{mode}: ball lost in any", lost, "false", not lost)
    if mode == "realtime":
        row("realtime (wire on): latency p50 / p99, ms",
            f"{c.get('latency_ms_p50')} / {c.get('latency_ms_p99')}")


def latency(cfg, seconds: float, fifo: int = LATENCY_FIFO_PRIORITY) -> None:
    off = cfg.replace(**{"sim.emulate_wire": False})
    # scheduled and with the CPU latency QoS (daemon.cpu_latency_us) as the unit runs the daemon
    with fifo_scheduling(fifo) as sched, cpu_latency.held(off.daemon.cpu_latency_us) as qos:
        result = run_realtime(off, "circle", duration_s=seconds)
    m = score(off, "circle", result)
    row("latency runs scheduled as", f"{sched}, {cpu_latency.describe(*qos)}")
    p99, mx, un = m.get("latency_ms_p99"), m.get("latency_ms_max"), m.get("frames_unanswered_pct")
    row("frame-to-command p50, ms (pty, wire off)", m.get("latency_ms_p50"))
    row("frame-to-command p99, ms (pty, wire off)", p99, "<= 0.5", p99 is not None and p99 <= 0.5)
    row("frame-to-command p99.9, ms (pty, wire off)", m.get("latency_ms_p999"))
    row("frame-to-command max, ms (pty, wire off)", mx, "<= 5", mx is not None and mx <= 5)
    row("frames unanswered, % (pty, wire off)", un, "<= 0.5", un is not None and un <= 0.5)
    row("host part p50 / p99 / max, ms (readable -> sent)",
        f"{m.get('host_response_ms_p50')} / {m.get('host_response_ms_p99')} / "
        f"{m.get('host_response_ms_max')}")
    row("deadline misses / ticks (pty, wire off)", f"{m['deadline_misses']} / {m['ticks']}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--realtime-s", type=float, default=10.0, help="seconds of each real-time run")
    ap.add_argument("--quick", action="store_true", help="skip the real-time runs")
    ap.add_argument("--latency-only", action="store_true",
                    help="only the frame-to-command latency run")
    ap.add_argument("--latency-fifo", type=int, default=LATENCY_FIFO_PRIORITY,
                    help="SCHED_FIFO priority of the latency run, as the systemd unit runs the "
                         "daemon (0: as started)")
    args = ap.parse_args()
    cfg = load_config(CONFIG)
    started = machine()
    if args.latency_only:
        latency(cfg, args.realtime_s, args.latency_fifo)
    else:
        loop_cost(cfg)
        decoder_rate()
        lockstep_speed(cfg)
        if not args.quick:
            latency(cfg, args.realtime_s, args.latency_fifo)
        closed_loop(cfg, "lockstep", args.realtime_s)
        if not args.quick:
            closed_loop(cfg, "realtime", args.realtime_s)
    print(f"machine: {started}")
    print(f"| {'figure':<46} | {'value':>12} | {'target':<7} | {'':<6} |")
    print(f"| {'-' * 46} | {'-' * 12}:| {'-' * 7} | {'-' * 6} |")
    for name, shown, target, verdict in ROWS:
        print(f"| {name:<46} | {shown:>12} | {target:<7} | {verdict:<6} |")
    print(f"load average at the end: {' '.join(Path('/proc/loadavg').read_text().split()[:3])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
