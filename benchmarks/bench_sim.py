"""Figures of the simulated rig's physics: cost of each part, accuracy against the plant rate.

    .venv/bin/python benchmarks/bench_sim.py [--quick]

Prints
  * us per Plant.step / Plant.step_sampled, and per RK4 step through model.plant_derivatives;
  * us per Servo.advance / Servo.advance_mid and per IRGrid.scan;
  * us per simulated second (and per 5 ms control tick) of SimulatedRig at several plant
    rates, replaying a closed-loop command sequence;
  * the largest ball position error over 2 s against a 10 kHz run of the same commands, per
    plant rate, for the rig (servo sampled at the RK4 stage times, steps split at servo
    kinks) and for the plain linear-input Plant.step;
  * a summary: per plant rate, the worst error and the physics cost per control tick.

Timings are the best of several repeats (the host is shared); the figure of one
model.plant_derivatives call is printed first to compare machines.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.model import InverseModel, RigParams, plant_derivatives  # noqa: E402
from balancer_daemon.sim.ir_grid import IRGrid  # noqa: E402
from balancer_daemon.sim.plant import Plant  # noqa: E402
from balancer_daemon.sim.rig import SimulatedRig  # noqa: E402
from balancer_daemon.sim.servo import Servo  # noqa: E402

CFG = load_config()
P = RigParams.from_config(CFG)
TICK = 1.0 / CFG.controller.rate_hz
RATES = (200.0, 400.0, 1000.0, 2000.0)
REF_RATE = 10000.0
TOL_M = 1e-6


def best_us(fn, number: int, repeat: int = 7) -> float:
    """Best-of-``repeat`` microseconds per call of ``fn`` (called ``number`` times a repeat)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, time.perf_counter() - t0)
    return best / number * 1e6


def at_rate(hz: float):
    return CFG.replace(**{"sim.plant_rate_hz": hz})


# --------------------------------------------------------------------------- parts

def row(label: str, us: float, unit: str = "us/call", note: str = "") -> None:
    print(f"{label:34s}{us:7.2f} {unit}{note}")


def bench_parts(quick: bool) -> None:
    n = 2000 if quick else 10000
    state = (0.01, -0.02, 0.1, 0.05, 3.0)
    u = (0.1, -0.05, 1.0, 0.5)
    row("model.plant_derivatives", best_us(lambda: plant_derivatives(0.0, state, u, P), n))

    plant = Plant(P)
    ref = Plant(P, reference=True)
    u0, u1 = (0.1, -0.05), (0.1025, -0.049)
    ua, um, ub = (0.1, -0.05, 1.0, 0.4), (0.10125, -0.0495, 1.0, 0.4), (0.1025, -0.049, 1.0, 0.4)

    def reset(p):
        p._x, p._y, p._px, p._py, p._s = state

    def lin():
        reset(plant)
        plant.step(0.0025, u0, u1)

    def sampled():
        reset(plant)
        plant.step_sampled(0.0025, ua, um, ub)

    def model_rk4():
        reset(ref)
        ref.step_sampled(0.0025, ua, um, ub)

    base = best_us(lambda: reset(plant), n)
    row("Plant.step (linear input)", best_us(lin, n) - base, "us/step")
    row("Plant.step_sampled", best_us(sampled, n) - base, "us/step")
    row("RK4 over model.plant_derivatives", best_us(model_rk4, n // 4) - base, "us/step")

    # a servo stepped every 2.5 ms and commanded every 8th step (every PWM frame)
    def servo_bench(method: str) -> float:
        servo = Servo.from_config(CFG.servo)
        call = getattr(servo, method)
        clock = iter(range(1, 10 ** 9))

        def one():
            k = next(clock)
            if k % 8 == 0:
                servo.command(0.1 if k % 16 else -0.1)
            call(k * 0.0025)

        def harness():
            k = next(clock)
            if k % 8 == 0:
                pass
            k * 0.0025
        return best_us(one, n) - best_us(harness, n)

    note = " (2.5 ms steps, a command per PWM frame)"
    row("Servo.advance", servo_bench("advance"), note=note)
    row("Servo.advance_mid", servo_bench("advance_mid"), note=note)

    rng = random.Random(0)
    pts = [(rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04)) for _ in range(256)]
    grid = IRGrid.from_config(CFG, random.Random(0))
    noisy = IRGrid.from_config(CFG.replace(**{"sensor.noise_m": 0.0005,
                                              "sensor.dropout_prob": 0.05}), random.Random(0))
    i = [0]

    def scan(g):
        x, y = pts[i[0] & 255]
        i[0] += 1
        g.scan(x, y, True)

    row("IRGrid.scan", best_us(lambda: scan(grid), n))
    row("IRGrid.scan (noise + dropouts)", best_us(lambda: scan(noisy), n))


# --------------------------------------------------------------------------- closed-loop inputs

SCENARIOS = {
    # name: (x0, y0, circle radius, circle frequency)
    "hold from (20,-15) mm": (0.020, -0.015, 0.0, 1.0),
    "circle r20 mm 1 Hz": (0.020, -0.015, 0.020, 1.0),
    "circle r30 mm 0.5 Hz": (0.0, 0.0, 0.030, 0.5),
    "circle r10 mm 2 Hz": (-0.030, 0.010, 0.010, 2.0),
}


def record_commands(x0, y0, radius, freq, seconds):
    """Commands of a PD on the true state (the config's gains through the inverse model's
    alpha, clamped to limits.phi_max) run at the reference rate: a closed-loop-like input."""
    im = InverseModel.from_params(P)
    c, lim = CFG.controller, CFG.limits.phi_max
    rig = SimulatedRig(at_rate(REF_RATE), x0, y0)
    cmds = []
    w = 2.0 * math.pi * freq
    for k in range(int(round(seconds / TICK))):
        t = k * TICK
        rig.advance_to(t)
        x, y, vx, vy, _, _ = rig.truth
        rx, ry = radius * math.cos(w * t), radius * math.sin(w * t)
        cmd = tuple(max(-lim, min(lim, im.alpha * (-c.kp * (p - r) - c.kd * v)))
                    for p, r, v in ((x, rx, vx), (y, ry, vy)))
        cmds.append(cmd)
        rig.command_servos(*cmd)
    return cmds


def replay_rig(hz, x0, y0, cmds):
    rig = SimulatedRig(at_rate(hz), x0, y0)
    out = []
    for k, cmd in enumerate(cmds):
        rig.advance_to(k * TICK)
        out.append((rig.plant.x, rig.plant.y))
        rig.command_servos(*cmd)
    return out


def replay_linear(hz, x0, y0, cmds):
    """The same, but the plant sees the servo angles linear in time over each step."""
    h = 1.0 / hz
    sx, sy = Servo.from_config(CFG.servo), Servo.from_config(CFG.servo)
    plant = Plant(P, x0, y0)
    u0 = (0.0, 0.0)
    n = 0
    out = []
    for k, cmd in enumerate(cmds):
        t = k * TICK
        while (n + 1) / hz <= t + 1e-6 * h:
            n += 1
            sx.advance(n / hz)
            sy.advance(n / hz)
            u1 = (sx.phi, sy.phi)
            plant.step(h, u0, u1)
            u0 = u1
        out.append((plant.x, plant.y))
        sx.command(cmd[0])
        sy.command(cmd[1])
    return out


def max_err(a, b) -> float:
    return max(math.hypot(p[0] - q[0], p[1] - q[1]) for p, q in zip(a, b))


def bench_rig(quick: bool) -> dict[float, float]:
    """Prints the cost of the rig per plant rate; returns us per control tick."""
    seconds = 0.5 if quick else 2.0
    x0, y0, radius, freq = SCENARIOS["circle r20 mm 1 Hz"]
    cmds = record_commands(x0, y0, radius, freq, seconds)
    costs: dict[float, float] = {}
    print(f"\nSimulatedRig, replaying {seconds:g} s of closed-loop commands "
          f"(advance_to + command_servos per {TICK * 1e3:g} ms tick)")
    for hz in RATES:
        def run():
            rig = SimulatedRig(at_rate(hz), x0, y0)
            for k, cmd in enumerate(cmds):
                rig.advance_to(k * TICK)
                rig.command_servos(*cmd)
        per_run = best_us(run, 1, 3 if quick else 5)
        per_s = per_run / seconds
        costs[hz] = per_s * TICK
        print(f"  {hz:6.0f} Hz  {per_s / 1e3:7.2f} ms per simulated second  "
              f"{per_s * TICK:6.1f} us per tick  ({1e6 / per_s:5.0f}x real time, physics only)")
    rig = SimulatedRig(CFG)

    def tick_io():
        rig.scan()
        rig.truth
    print(f"  scan() + truth per tick: {best_us(tick_io, 5000):.2f} us")
    return costs


def bench_accuracy(quick: bool) -> dict[float, float]:
    """Prints the error table; returns the worst error (m) per plant rate."""
    seconds = 0.5 if quick else 2.0
    print(f"\nLargest position error over {seconds:g} s against {REF_RATE:g} Hz, same commands "
          "(um):")
    head = "".join(f"{hz:>9.0f}" for hz in RATES)
    print(f"  {'scenario':24s} {'input':8s}{head}")
    worst = {hz: 0.0 for hz in RATES}
    for name, (x0, y0, radius, freq) in SCENARIOS.items():
        cmds = record_commands(x0, y0, radius, freq, seconds)
        ref = replay_rig(REF_RATE, x0, y0, cmds)
        errs = {hz: max_err(ref, replay_rig(hz, x0, y0, cmds)) for hz in RATES}
        for hz in RATES:
            worst[hz] = max(worst[hz], errs[hz])
        print(f"  {name:24s} {'sampled':8s}" + "".join(f"{errs[hz] * 1e6:9.3f}" for hz in RATES))
        lin = {hz: max_err(ref, replay_linear(hz, x0, y0, cmds)) for hz in RATES}
        print(f"  {'':24s} {'linear':8s}" + "".join(f"{lin[hz] * 1e6:9.3f}" for hz in RATES))
    print(f"  {'worst (rig, sampled)':24s} {'':8s}"
          + "".join(f"{worst[hz] * 1e6:9.3f}" for hz in RATES))
    return worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (a smoke test)")
    args = ap.parse_args(argv)
    bench_parts(args.quick)
    costs = bench_rig(args.quick)
    worst = bench_accuracy(args.quick)
    print("\nSummary: plant rate, worst position error, physics cost per control tick")
    for hz in RATES:
        mark = "  < 1 um" if worst[hz] < TOL_M else ""
        print(f"  {hz:6.0f} Hz  {worst[hz] * 1e6:8.3f} um  {costs[hz]:6.1f} us/tick{mark}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
