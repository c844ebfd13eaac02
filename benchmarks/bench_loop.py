"""Microseconds per ControlLoop.step (the whole tick: estimator, controller, supervisor,
telemetry record, command message), on a ball the loop is actually balancing.

    python benchmarks/bench_loop.py [--ticks N] [--replay] [--set KEY=VALUE ...]

``--set`` overrides a config key (YAML value, e.g. ``--set estimator.plate_rate_model=false``),
so the cost of a feature, or a run comparable with an older commit's config, is one A/B away.
Against an older commit: check it out beside this one (``git worktree add --detach /tmp/old
COMMIT``) and run both copies' ``benchmarks/bench_loop.py`` in alternation, several rounds,
comparing medians (the machine's load moves absolute figures); with the older commit's
settings passed as ``--set`` for a like-for-like figure.  A change meant to be purely
mechanical must also leave ``benchmarks/lockstep_fingerprint.py`` unchanged.  Timings on a
shared machine are noisy; ``valgrind --tool=cachegrind`` counts instructions
deterministically (the difference of two runs of different lengths, per tick).

Frames come from a minimal per-axis plant driven by the loop's own commands (servo lag,
grid quantisation, one scan of latency) so the estimator and controller run their real
paths; the plant is stepped outside the timed region.  ``--replay`` records such a run's
frames first and times a fresh loop fed those frames, with nothing run between two ticks
(no plant: its memory traffic does not evict the loop's), for a steadier figure of the
tick alone; the default figure is the closed-loop one, comparable with older commits' runs
of this benchmark.  Also prints where the time goes
(the parts timed separately, at the state the run ended in).  The budget is ~20 us per
tick: the lock-step simulator must run the whole rig at >= 100x real time (< 50 us per
tick for everything).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.config import ConfigError, load_config  # noqa: E402
from balancer_daemon.loop import ControlLoop  # noqa: E402
from balancer_daemon.model import RigParams, feedforward_accel, forward_model_exact  # noqa: E402
from balancer_daemon.trajectories import Circle, Hold  # noqa: E402
from firmware_protocol import Ball, Servo, servo_command  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"


class TinyPlant:
    """Both axes: servo lag, still-plate forward model, cell-centre quantisation."""

    def __init__(self, cfg):
        self.p = RigParams.from_config(cfg)
        self.tau = cfg.servo.time_constant_s
        self.pitch = cfg.sensor.pitch_m
        self.period = 1.0 / cfg.controller.rate_hz
        self.x, self.v = [0.01, -0.01], [0.0, 0.0]
        self.phi, self.cmd = [0.0, 0.0], [0.0, 0.0]

    def step(self, k: int) -> Ball:
        h = self.period / 5
        for a in range(2):
            for _ in range(5):
                self.phi[a] += (self.cmd[a] - self.phi[a]) * (1 - math.exp(-h / self.tau))
                acc = forward_model_exact(self.phi[a], self.v[a], self.p)
                self.x[a] += self.v[a] * h
                self.v[a] += acc * h
        q = [(math.floor(c / self.pitch) + 0.5) * self.pitch for c in self.x]
        return Ball(int(round((k + 1) * self.period * 1e6)) & 0xFFFF_FFFF, q[0], q[1], True, 16)


def run(cfg, traj, n: int):
    """n ticks; returns the loop and the per-step costs in ns."""
    loop = ControlLoop(cfg, traj, t0=0.0)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    plant = TinyPlant(cfg)
    frame = None
    costs = []
    pc = time.perf_counter_ns
    step = loop.step
    for k in range(n):
        now = k * plant.period + 0.0005
        t0 = pc()
        cmd, _rec = step(now, frame)
        costs.append(pc() - t0)
        if isinstance(cmd, Servo):
            plant.cmd[0], plant.cmd[1] = cmd.phi_x_rad, cmd.phi_y_rad
        frame = plant.step(k)
    return loop, costs


def record_frames(cfg, traj, n: int) -> list:
    """The frames of an n-tick closed-loop run (None before the first), in tick order."""
    loop = ControlLoop(cfg, traj, t0=0.0)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    plant = TinyPlant(cfg)
    frame, frames = None, []
    for k in range(n):
        frames.append(frame)
        cmd, _rec = loop.step(k * plant.period + 0.0005, frame)
        if isinstance(cmd, Servo):
            plant.cmd[0], plant.cmd[1] = cmd.phi_x_rad, cmd.phi_y_rad
        frame = plant.step(k)
    return frames


def replay(cfg, traj, frames: list):
    """A fresh loop fed ``frames`` (same ticks as the run that recorded them); returns the
    loop and the per-step costs in ns, nothing but ``step`` run between the timings."""
    loop = ControlLoop(cfg, traj, t0=0.0)
    loop.link_handshaking(0.0)
    loop.link_up(0.0)
    period = 1.0 / cfg.controller.rate_hz
    costs = []
    pc = time.perf_counter_ns
    step = loop.step
    for k, frame in enumerate(frames):
        now = k * period + 0.0005
        t0 = pc()
        step(now, frame)
        costs.append(pc() - t0)
    return loop, costs


def loop_side(loop, n: int = 20000) -> float:
    """Microseconds of a balancing tick without the estimator: ``process``,
    ``predict_ahead`` and ``command`` replaced by stubs returning what they returned last
    (the supervisor, kick recovery, controller, deadband, Servo message and record run).
    Leaves the loop's estimator stubbed: call it last."""
    est = loop.estimator
    now = loop._last_now
    status, pred = est.status, est.predict_ahead(now)
    est.process = lambda _now, _frame: status
    est.predict_ahead = lambda _now: pred
    est.command = lambda _now, _x, _y: None
    period = 1.0 / loop.cfg.controller.rate_hz
    step = loop.step
    pc = time.perf_counter_ns
    t0 = pc()
    for k in range(1, n + 1):
        step(now + k * period, None)
    return (pc() - t0) / n / 1e3


def parts(loop, n: int = 20000) -> dict[str, float]:
    """Microseconds of the tick's parts, each repeated at the loop's present state."""
    est, ctl = loop.estimator, loop.controller
    now = loop._last_now
    ref = loop.trajectory.at(now)
    pred = est.predict_ahead(now)
    pc = time.perf_counter_ns

    def us(f) -> float:
        t0 = pc()
        for _ in range(n):
            f()
        return (pc() - t0) / n / 1e3

    out = {"predict_ahead": us(lambda: est.predict_ahead(now)),
           "controller.update": us(lambda: ctl.update(0.005, ref, pred, ref)),
           "Servo message": us(lambda: servo_command(0.01, -0.01)),
           # the feedforward on a turning reference (a Circle's, every tick; a Hold has none)
           "feedforward_accel": us(lambda: feedforward_accel(0.01, 0.02, 0.3, -0.2, 1.0, 2.0,
                                                             loop.params, loop.model))}
    out["loop side (estimator stubbed)"] = loop_side(loop, n)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--replay", action="store_true",
                    help="time a replay of a recorded run's frames (no plant between ticks)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config key (dotted, YAML value); repeatable")
    args = ap.parse_args()
    cfg = load_config(CONFIG)
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set {item!r}: expected KEY=VALUE")
        try:
            cfg = cfg.replace(**{key.strip(): yaml.safe_load(value)})
        except (TypeError, ValueError, AttributeError, yaml.YAMLError, ConfigError) as exc:
            ap.error(f"--set {item!r}: " + " ".join(str(exc).split()))
    if args.set:
        print("config overrides: " + ", ".join(args.set))
    for traj in (Hold(0.0, 0.0), Circle(0.02, 3.0)):
        best = None
        frames = record_frames(cfg, traj, args.ticks) if args.replay else None
        for _ in range(3):
            loop, costs = run(cfg, traj, args.ticks) if frames is None else replay(cfg, traj, frames)
            steady = sorted(costs[200:])
            med = statistics.median(steady) / 1e3
            if best is None or med < best[0]:
                best = (med, statistics.fmean(steady) / 1e3, steady[int(0.99 * len(steady))] / 1e3,
                        loop)
        med, mean, p99, loop = best
        if type(traj) is Hold:
            hold_loop = loop
        print(f"ControlLoop.step{' (replay)' if args.replay else ''}, "
              f"{type(traj).__name__:<6} ({loop.supervisor.state_name}): "
              f"median {med:6.2f} us, mean {mean:6.2f} us, p99 {p99:6.2f} us per tick "
              f"(best of 3 x {args.ticks})")
    print("  of which (Hold, repeated alone): " + ", ".join(
        f"{k} {v:.1f} us" for k, v in parts(hold_loop).items())
        + "; the rest of a tick is the estimator's frame update")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
