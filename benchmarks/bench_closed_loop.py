"""Closed-loop targets on the reference rig (issue #5), measured, not asserted.

Default config, default sensor and servo models.  Prints one line per target with the
measured figure and whether it meets the target, then the lock-step speed and a real-time
run over a pty at the control rate.

    python benchmarks/bench_closed_loop.py [--realtime-s 10] [--quick]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.simulation import run_lockstep, run_realtime, score  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"


def line(name: str, value, target: str, ok: bool) -> None:
    shown = "n/a" if value is None else (f"{value:.4g}" if isinstance(value, float) else str(value))
    print(f"  {name:<44} {shown:>10}   target {target:<10} {'MET' if ok else 'MISSED'}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--realtime-s", type=float, default=10.0, help="seconds of the real-time run")
    ap.add_argument("--quick", action="store_true", help="skip the real-time run")
    args = ap.parse_args()
    cfg = load_config(CONFIG)
    print("closed loop, lock-step, reference rig (metrics from the simulator's true ball position)")
    m = {name: score(cfg, name, run_lockstep(cfg, name)) for name in
         ("step", "hold", "circle", "figure8", "square", "disturbance")}
    s = m["step"]
    line("step settling_time_s", s["settling_time_s"], "<= 0.6",
         s["settling_time_s"] is not None and s["settling_time_s"] <= 0.6)
    line("step overshoot_pct", s["overshoot_pct"], "<= 3", s["overshoot_pct"] <= 3)
    line("step steady_state_rms_mm", s["steady_state_rms_mm"], "<= 0.4", s["steady_state_rms_mm"] <= 0.4)
    h = m["hold"]
    line("hold steady_state_rms_mm", h["steady_state_rms_mm"], "<= 0.4", h["steady_state_rms_mm"] <= 0.4)
    line("hold ball_lost", h["ball_lost"], "false", not h["ball_lost"])
    c = m["circle"]
    line("circle tracking_rms_mm", c["tracking_rms_mm"], "<= 1.5", c["tracking_rms_mm"] <= 1.5)
    for name in ("figure8", "square"):
        print(f"  {name + ' tracking_rms_mm':<44} {m[name]['tracking_rms_mm']:>10.3f}   (no target)")
    d = m["disturbance"]
    line("disturbance max_deviation_mm", d["max_deviation_mm"], "<= 15", d["max_deviation_mm"] <= 15)
    worst = max((v if v is not None else float("inf")) for v in d["kick_resettle_s"])
    line("disturbance resettle (2 mm) after each kick, s", worst, "<= 1.0", worst <= 1.0)

    print("lock-step speed")
    factors = []
    for _ in range(3):
        r = run_lockstep(cfg, "circle", duration_s=10.0)
        factors.append(r.realtime_factor)
    best = max(factors)
    us_per_tick = 1e6 / (best * cfg.controller.rate_hz)
    line("realtime_factor (circle, 10 s, best of 3)", best, ">= 100", best >= 100)
    print(f"  {'cost per control tick, us (all of it)':<44} {us_per_tick:>10.1f}")

    if not args.quick:
        print(f"real time over a pty at {cfg.controller.rate_hz:g} Hz ({args.realtime_s:g} s, circle)")
        r = run_realtime(cfg, "circle", duration_s=args.realtime_s)
        mr = score(cfg, "circle", r)
        pct = 100.0 * mr["deadline_misses"] / max(1, mr["ticks"])
        line("deadline misses (> 1 ms late), % of ticks", pct, "< 0.1", pct < 0.1)
        print(f"  {'ticks / misses':<44} {mr['ticks']:>5} / {mr['deadline_misses']}")
        print(f"  {'circle tracking_rms_mm (real time)':<44} {mr['tracking_rms_mm']:>10.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
