"""balancer identify against simulated rigs with hidden differences: accuracy, measured.

Lock-step; the experiment believes the shipped config, each rig differs from it as listed.
Prints per rig and seed the error of what identify would write (servo.dead_time_s, lag per
axis, zero offsets), whether the axis mapping is right, the noise and play it saw, and the
rig time used; then the worst figures against the issue's targets (dead time 10 ms, lag 25 %,
offsets 3 mrad, mapping always, under 60 s).

    python benchmarks/bench_identify.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.identify import analyse, config_changes  # noqa: E402
from balancer_daemon.model import per_axis  # noqa: E402
from balancer_daemon.simulation import identify_lockstep  # noqa: E402

RIGS = [
    ("slow servo, axes y,-x", {"servo.dead_time_s": 0.06, "servo.time_constant_s": 0.04,
                               "sensor.axes": "y,-x", "servo.zero_offset_rad": [0.02, -0.015]}),
    ("play + noise, axes -y,x", {"sensor.axes": "-y,x", "servo.zero_offset_rad": [-0.02, 0.02],
                                 "servo.backlash_rad": 0.015, "sensor.noise_m": 0.0005}),
    ("uneven servos, axes -x,-y", {"servo.time_constant_s": [0.015, 0.035],
                                   "servo.dead_time_s": 0.03, "sensor.axes": "-x,-y",
                                   "servo.zero_offset_rad": [0.01, 0.0]}),
    ("the reference rig", {}),
]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    cfg = load_config()
    worst = {"dead": 0.0, "lag": 0.0, "off": 0.0, "time": 0.0, "axes_wrong": 0, "failed": 0}
    for name, over in RIGS:
        plant = cfg.replace(**over)
        for seed in range(args.seeds):
            loop, _rig = identify_lockstep(cfg, plant, seed=seed)
            if loop.phase != "done":
                worst["failed"] += 1
                print(f"  {name:<28} seed {seed}: FAILED: {loop.failure}")
                continue
            r = analyse(loop)
            ch = config_changes(cfg, r)
            dead = ch["servo.dead_time_s"] - plant.servo.dead_time_s
            lag = per_axis(plant.servo.time_constant_s)
            lag_err = max(abs(f.lag_s / lag[k] - 1.0) for k, f in enumerate((r.x, r.y)))
            off_err = max(abs(f.zero_offset_rad - plant.servo.zero_offset_rad[k])
                          for k, f in enumerate((r.x, r.y)))
            ok = r.axes == plant.sensor.axes.replace(" ", "")
            worst["dead"] = max(worst["dead"], abs(dead))
            worst["lag"] = max(worst["lag"], lag_err)
            worst["off"] = max(worst["off"], off_err)
            worst["time"] = max(worst["time"], r.rig_time_s)
            worst["axes_wrong"] += not ok
            print(f"  {name:<28} seed {seed}: dead time {dead * 1e3:+5.1f} ms, lag "
                  f"{lag_err * 100:4.0f} %, offsets {off_err * 1e3:4.2f} mrad, axes "
                  f"{'right' if ok else 'WRONG'}, noise {r.noise_m * 1e3:.2f} mm, play "
                  f"{0.5 * (r.x.backlash_rad + r.y.backlash_rad) * 1e3:.0f} mrad, "
                  f"{r.rig_time_s:.1f} s", flush=True)
    print(f"worst: dead time {worst['dead'] * 1e3:.1f} ms (target 10), lag {worst['lag'] * 100:.0f} % "
          f"(25), offsets {worst['off'] * 1e3:.2f} mrad (3), axes wrong {worst['axes_wrong']} (0), "
          f"failed {worst['failed']}, rig time {worst['time']:.1f} s (60)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
