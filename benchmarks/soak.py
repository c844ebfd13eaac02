"""Soak: the daemon against the simulated rig over a pty, in real time, with light faults.

    python benchmarks/soak.py [--seconds 600] [--faults SPEC] [--scenario hold]

The production wiring (``daemon.build_runner``: real clock, serial link over the pty path,
telemetry ring buffer) runs in this process; ``balancer simrig`` runs in a child with the
faults.  Prints frames in and out, lost (sequence gaps), CRC errors, the rig's
frame-to-command latency (p50/p99/p99.9/max), deadline misses, the resident memory of
this process at start (after a 10 s warm-up) and end, and whether the ball stayed on.
Exit status 1 when a target is missed (memory growth >= 5 MB, a crash, a ball lost).
``make soak`` runs it (``SOAK_S`` sets the length).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_latency import fifo_scheduling  # noqa: E402

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.daemon import build_runner  # noqa: E402
from balancer_daemon.gc_idle import IdleCollector  # noqa: E402
from balancer_daemon.simulation import SCENARIOS, trajectory_of  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"
LIGHT_FAULTS = "corrupt=0.002,drop=0.005,garbage=0.001"
#: Warm-up beyond the telemetry ring's length: memory is measured with the ring already full.
WARMUP_EXTRA_S = 5.0
RSS_GROWTH_LIMIT_MB = 5.0


def rss_mb() -> float:
    """Resident set size of this process, MB (VmRSS of /proc/self/status)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=float(os.environ.get("SOAK_S", 600)))
    ap.add_argument("--faults", default=LIGHT_FAULTS)
    ap.add_argument("--scenario", default="hold", choices=sorted(SCENARIOS))
    ap.add_argument("--fifo", type=int, default=10,
                    help="SCHED_FIFO priority of the daemon and the rig, as the systemd unit runs "
                         "the daemon, where permitted (0: as started)")
    args = ap.parse_args()
    with fifo_scheduling(args.fifo) as sched:
        return soak(args, sched)


def soak(args, sched: str) -> int:
    cfg = load_config(CONFIG)
    warmup_s = cfg.daemon.telemetry_buffer_s + WARMUP_EXTRA_S
    total = warmup_s + args.seconds
    print(f"soak: {args.seconds:g} s (+{warmup_s:g} s warm-up) of {args.scenario} in real time over "
          f"a pty, faults {args.faults or 'none'}, {sched}; load average {loadavg()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="balancer-soak-") as tmp:
        link_path, stats_path = Path(tmp) / "rig", Path(tmp) / "rig.json"
        cmd = [sys.executable, "-m", "balancer_daemon.cli", "simrig", "--config", str(CONFIG),
               "--link", str(link_path), "--scenario", args.scenario, "--stats", str(stats_path),
               "--duration", repr(total + 5.0)]
        if args.faults:
            cmd += ["--faults", args.faults]
        child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        crashed = None
        t0 = time.monotonic()
        try:
            deadline = time.monotonic() + 15.0
            while not link_path.exists():
                if child.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("simrig did not start: " + (child.stderr.read() or ""))
                time.sleep(0.01)
            runner, _buffer = build_runner(cfg, str(link_path), trajectory_of(args.scenario))
            collector = IdleCollector() if cfg.daemon.gc_in_idle else None
            if collector is not None:           # as the daemon's Service.run does
                collector.start()
                runner.idle = collector.collect
            try:
                runner.run(warmup_s)
                rss0 = rss_mb()
                n_transitions0 = len(runner.loop.supervisor.transitions)
                ticks0, misses0 = runner.stats.ticks, runner.stats.deadline_misses
                t0 = time.monotonic()
                next_report = t0 + 60.0

                def stop() -> bool:
                    nonlocal next_report
                    now = time.monotonic()
                    if now >= next_report:
                        next_report += 60.0
                        print(f"  ... {now - t0:.0f} s, RSS {rss_mb():.1f} MB, state "
                              f"{runner.loop.supervisor.state_name}, load {loadavg()}", flush=True)
                    return now - t0 >= args.seconds

                runner.run(None, should_stop=stop)
                rss1 = rss_mb()
            except Exception as exc:  # the point of a soak: report it, do not hide it
                crashed = f"{type(exc).__name__}: {exc}"
                rss0 = rss1 = float("nan")
                ticks0 = misses0 = n_transitions0 = 0
            finally:
                if collector is not None:
                    collector.stop()
                runner.link.level_and_close()
        finally:
            if child.poll() is None:
                child.send_signal(signal.SIGTERM)
            try:
                child.communicate(timeout=10.0)
            except subprocess.TimeoutExpired:
                child.kill()
                child.communicate()
        rig = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    c = runner.link.counters
    transitions = runner.loop.supervisor.transitions[n_transitions0:]
    lost = [tr for tr in transitions if "BALL_LOST" in str(tr[2])]
    ticks, misses = runner.stats.ticks - ticks0, runner.stats.deadline_misses - misses0
    rows = [
        ("frames in (valid, host)", c.frames_rx), ("frames out (host)", c.frames_tx),
        ("frames lost (sequence gaps)", c.seq_gaps), ("CRC errors", c.crc_errors),
        ("frames dropped by the decoder, all reasons", c.dropped_total),
        ("BALL frames sent by the rig", rig.get("balls_sent")),
        ("frames unanswered, %", rig.get("frames_unanswered_pct")),
        ("latency p50, ms", rig.get("latency_ms_p50")), ("latency p99, ms", rig.get("latency_ms_p99")),
        ("latency p99.9, ms", rig.get("latency_ms_p999")), ("latency max, ms", rig.get("latency_ms_max")),
        ("ticks / deadline misses", f"{ticks} / {misses}"),
        ("host part p99 / max, ms (readable -> sent)",
         f"{_ms(runner.stats.response.quantile(0.99))} / {_ms(runner.stats.response.max_s)}"),
        ("garbage collections in the idle time (gen 0/1/2)",
         "off" if collector is None else "/".join(map(str, collector.collections))),
        ("rig process: latest wake-up, ms / stalls > 20 ms",
         f"{rig.get('rig_late_ms_max')} / {rig.get('rig_stalls_over_20ms')}"),
        ("faults injected", json.dumps(rig.get("faults_injected", {}))),
        ("RSS start / end, MB", f"{rss0:.2f} / {rss1:.2f}"),
        ("ball fell off", rig.get("fell_off_at_s")),
        ("supervisor transitions after warm-up", "; ".join(
            f"{tr[2].name} at {tr[0] - t0:.1f} s ({tr[3]})" for tr in transitions[:8]) or "none"),
        ("crash", crashed), ("load average at the end", loadavg()),
    ]
    for name, value in rows:
        print(f"  {name:<44} {value}")
    growth = rss1 - rss0
    ok = (crashed is None and growth < RSS_GROWTH_LIMIT_MB and not lost
          and rig.get("fell_off_at_s") is None)
    print(f"soak {'PASSED' if ok else 'FAILED'}: RSS growth {growth:+.2f} MB (limit "
          f"{RSS_GROWTH_LIMIT_MB:g}), crash {'none' if crashed is None else crashed}, "
          f"ball lost {bool(lost) or rig.get('fell_off_at_s') is not None}")
    return 0 if ok else 1


def _ms(s) -> str:
    return "n/a" if s is None else f"{s * 1e3:.3f}"


if __name__ == "__main__":
    sys.exit(main())
