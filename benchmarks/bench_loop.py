"""Microseconds per ControlLoop.step (the whole tick: estimator, controller, supervisor,
telemetry record, command message), on a ball the loop is actually balancing.

    python benchmarks/bench_loop.py [--ticks N]

Frames come from a minimal per-axis plant driven by the loop's own commands (servo lag,
grid quantisation, one scan of latency) so the estimator and controller run their real
paths; the plant is stepped outside the timed region.  The budget is ~20 us per tick
(the lock-step simulator must run the whole rig at >= 100x real time: < 50 us per tick
for everything).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.loop import ControlLoop  # noqa: E402
from balancer_daemon.model import RigParams, forward_model_exact  # noqa: E402
from balancer_daemon.trajectories import Circle, Hold  # noqa: E402
from firmware_protocol import Ball, Servo  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"


def frames(cfg, loop, n, traj_name):
    """Yield (now, frame) for n ticks, closing the loop on a tiny plant (not timed)."""
    p = RigParams.from_config(cfg)
    period = 1.0 / cfg.controller.rate_hz
    tau = cfg.servo.time_constant_s
    pitch = cfg.sensor.pitch_m
    x, v, phi, cmd = [0.01, -0.01], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
    pending = None
    for k in range(n):
        now = k * period + 0.0005
        yield now, pending
        # the loop's command (set by the caller through `cmd`) drives the plant for a period
        for a in range(2):
            for _ in range(5):
                h = period / 5
                phi[a] += (cmd[a] - phi[a]) * (1 - math.exp(-h / tau))
                acc = forward_model_exact(phi[a], v[a], p)
                x[a] += v[a] * h
                v[a] += acc * h
        q = [(math.floor(c / pitch) + 0.5) * pitch for c in x]
        pending = Ball(int(round((k + 1) * period * 1e6)) & 0xFFFF_FFFF, q[0], q[1], True, 16)
        frames.cmd = cmd


def run(cfg, traj, n):
    loop = ControlLoop(cfg, traj, t0=0.0)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    gen = frames(cfg, loop, n, type(traj).__name__)
    cmd_ref = None
    costs = []
    pc = time.perf_counter_ns
    step = loop.step
    for now, fr in gen:
        t0 = pc()
        cmd, _rec = step(now, fr)
        t1 = pc()
        costs.append(t1 - t0)
        if cmd_ref is None:
            cmd_ref = getattr(frames, "cmd", None)
        if isinstance(cmd, Servo) and cmd_ref is not None:
            cmd_ref[0], cmd_ref[1] = cmd.phi_x_rad, cmd.phi_y_rad
    return loop, costs


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=20000)
    args = ap.parse_args()
    cfg = load_config(CONFIG)
    for traj in (Hold(0.0, 0.0), Circle(0.02, 3.0)):
        best = None
        for _ in range(3):
            loop, costs = run(cfg, traj, args.ticks)
            steady = sorted(costs[200:])
            med = statistics.median(steady) / 1e3
            mean = statistics.fmean(steady) / 1e3
            p99 = steady[int(0.99 * len(steady))] / 1e3
            if best is None or med < best[0]:
                best = (med, mean, p99, loop.supervisor.state.name)
        med, mean, p99, state = best
        print(f"ControlLoop.step, {type(traj).__name__:<6} ({state}): median {med:6.2f} us, "
              f"mean {mean:6.2f} us, p99 {p99:6.2f} us per tick (best of 3 x {args.ticks})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
