"""Frame-to-command latency over the pty, A/B: variants alternated in one session.

    python benchmarks/bench_latency.py [--runs 3] [--seconds 10] \
        --variant base: --variant spin:daemon.spin_before_frame_s=0.0005 \
        --variant fifo:fifo=10

A variant is ``NAME:KEY=VALUE,KEY=VALUE`` (config overrides, values as YAML; nothing after
the colon: the shipped config); the pseudo-key ``fifo=N`` runs that variant (the daemon loop
here and the rig child, which inherits it) under SCHED_FIFO priority N.  Every run is the
``circle`` scenario in real time with wire emulation off (what ``make bench``'s latency row
measures); the runs go round-robin (base, spin, fifo, base, ...) so that a change in the
machine's load hits every variant alike.  Prints one line per run and the median of each
figure per variant.  The machine is shared: the load average is printed; nothing is asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import statistics
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon import cpu_latency  # noqa: E402
from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.simulation import run_realtime, score  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"
FIGURES = ("latency_ms_p50", "latency_ms_p99", "latency_ms_p999", "latency_ms_max",
           "frames_unanswered_pct", "host_response_ms_p99", "host_cpu_pct")
SHORT = ("p50", "p99", "p99.9", "max", "unans%", "host p99", "cpu%")


def parse_variant(text: str) -> tuple[str, dict, int]:
    """``NAME:K=V,...`` -> (name, config overrides, SCHED_FIFO priority or 0)."""
    name, _, spec = text.partition(":")
    overrides, fifo = {}, 0
    for item in filter(None, (s.strip() for s in spec.split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise SystemExit(f"bad variant item {item!r}: KEY=VALUE")
        if key == "fifo":
            fifo = int(value)
        else:
            overrides[key] = yaml.safe_load(value)
    return name or "base", overrides, fifo


@contextlib.contextmanager
def fifo_scheduling(priority: int):
    """This process (and the rig child it starts) under SCHED_FIFO ``priority`` for the
    block, as the systemd unit runs the daemon (0: unchanged); yields what it runs under."""
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    label = "SCHED_OTHER"
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            label = f"SCHED_FIFO {priority}"
        except OSError as exc:
            label = f"SCHED_OTHER (SCHED_FIFO refused: {exc.strerror})"
    try:
        yield label
    finally:
        os.sched_setscheduler(0, *before)


def one_run(cfg, overrides: dict, fifo: int, seconds: float) -> dict:
    run_cfg = cfg.replace(**{"sim.emulate_wire": False, **overrides})
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    with fifo_scheduling(fifo), cpu_latency.held(run_cfg.daemon.cpu_latency_us):
        result = run_realtime(run_cfg, "circle", duration_s=seconds)
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    m = score(run_cfg, "circle", result)
    # the daemon side's CPU over the run (its start-up and warm-up included), % of one core
    used = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    m["host_cpu_pct"] = round(100.0 * used / (seconds + 1.0), 1)
    return {k: m.get(k) for k in FIGURES}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--variant", action="append", default=[])
    args = ap.parse_args()
    variants = [parse_variant(v) for v in (args.variant or ["base:"])]
    cfg = load_config(CONFIG)
    results: dict[str, list[dict]] = {v[0]: [] for v in variants}
    print("load average at the start:", " ".join(Path("/proc/loadavg").read_text().split()[:3]))
    for i in range(args.runs):
        for name, overrides, fifo in variants:
            m = one_run(cfg, overrides, fifo, args.seconds)
            results[name].append(m)
            load = Path("/proc/loadavg").read_text().split()[0]
            print(f"run {i + 1} {name:<14} " + "  ".join(f"{s} {m[k]}" for s, k in zip(SHORT, FIGURES))
                  + f"  load {load}", flush=True)
    print("median of the runs, ms (unanswered in %):")
    print(f"| {'variant':<14} | " + " | ".join(f"{s:>8}" for s in SHORT) + " |")
    for name, runs in results.items():
        med = [statistics.median(r[k] for r in runs if r[k] is not None) if any(
            r[k] is not None for r in runs) else None for k in FIGURES]
        print(f"| {name:<14} | " + " | ".join(f"{v:>8.3f}" if v is not None else f"{'n/a':>8}"
                                              for v in med) + " |")
    print("load average at the end:", " ".join(Path("/proc/loadavg").read_text().split()[:3]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
