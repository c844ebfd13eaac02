"""The daemon on rigs that differ from its config (issue: rig bring-up), measured, not asserted.

Lock-step, the shipped config as the daemon's belief; each row's rig has differences the
daemon is not told (the finer grids are declared).  Prints the Markdown table the README
shows, and how long the integral takes to remove a 0.03 rad level offset nobody declared.

    python benchmarks/bench_robustness.py [--config FILE] [--sweep]

``--sweep`` adds, per rig, six step targets and six releases of the hold (single lock-step
runs are chaotic: where the ball comes to rest between beams decides a figure) and a step
after a 3 s catch of a released ball, with ``estimator.dead_time_adapt`` off and on.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.robustness import (VARIANTS, format_table,  # noqa: E402
                                        level_offset_removal_s, robustness_table)
from balancer_daemon.sim.scenarios import TrajectorySpec, get_scenario  # noqa: E402
from balancer_daemon.simulation import run_lockstep, score  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"


#: Step targets of the sweep, m (the step starts at the centre).
TARGETS = ((0.030, 0.0), (-0.020, 0.010), (0.011, -0.025), (0.025, 0.015), (-0.028, -0.005),
           (0.005, 0.028))
#: Releases of the hold: x, y (m), vx, vy (m/s).
RELEASES = ((0.020, -0.015, 0.02, -0.01), (-0.02, 0.01, 0.015, 0.0), (0.01, 0.02, -0.02, 0.01),
            (0.0, 0.0, 0.025, -0.02), (-0.015, -0.02, 0.0, 0.02), (0.025, 0.0, -0.02, 0.0))
#: The step after a catch: released here, the step at this time (s).
CATCH_RELEASE, CATCH_STEP_S = (0.020, 0.02, -0.015, -0.01), 3.0


def _step(st, tx, ty, **world):
    sc = dataclasses.replace(st, trajectory=TrajectorySpec(
        "Step", {**st.trajectory.args, "x1": tx, "y1": ty,
                 **({"t_step_s": CATCH_STEP_S} if world else {})}))
    return dataclasses.replace(sc, world=dataclasses.replace(sc.world, **world)) if world else sc


def _run(daemon, plant, sc):
    m = score(daemon, sc, run_lockstep(daemon, sc, plant_cfg=plant))
    t = m["settling_time_s"]
    return (math.inf if t is None else t), m["steady_state_rms_mm"], bool(m["ball_lost"])


def sweep_lines(cfg) -> None:
    """Per rig and observer setting: step settling per target (and median), hold RMS
    median/max over the releases, the step after a catch, balls lost."""
    st, ho = get_scenario("step"), get_scenario("hold")
    f = "{:.2f}".format
    for on in (False, True):
        print(f"\nestimator.dead_time_adapt {str(on).lower()}: {len(TARGETS)} step targets, "
              f"{len(RELEASES)} releases, the step after a {CATCH_STEP_S:g} s catch")
        lost_all = 0
        for v in VARIANTS:
            daemon, plant = v.configs(cfg.replace(**{"estimator.dead_time_adapt": on}))
            steps = [_run(daemon, plant, _step(st, *t)) for t in TARGETS]
            holds = [_run(daemon, plant, dataclasses.replace(
                ho, world=dataclasses.replace(ho.world, initial=r))) for r in RELEASES]
            after = [_run(daemon, plant, _step(st, *t, duration_s=6.0, initial=CATCH_RELEASE))
                     for t in TARGETS]
            lost = sum(r[2] for r in steps + holds + after)
            lost_all += lost
            s = [r[0] for r in steps]
            h = [r[1] for r in holds]
            a = [r[0] for r in after]
            print(f"  {v.name}: step {' '.join(f(x) for x in s)} (median {f(statistics.median(s))}"
                  f" s); hold median {f(statistics.median(h))} max {f(max(h))} mm; after the "
                  f"catch {' '.join(f(x) for x in a)} s; lost {lost}")
        print(f"  balls lost, all rows: {lost_all}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--sweep", action="store_true",
                    help="also the multi-target sweep, dead-time observer off and on")
    args = ap.parse_args()
    cfg = load_config(args.config)
    c = cfg.controller
    print(f"robustness, lock-step, daemon config {args.config} (kp {c.kp:g}, ki {c.ki:g}, "
          f"kd {c.kd:g}); 30 mm shaped step and the released-ball hold")
    wall = time.perf_counter()
    print(format_table(robustness_table(cfg)))
    t = level_offset_removal_s(cfg)
    print(f"\nundeclared 0.03 rad level offset: ball within 1 mm of the centre for good after "
          f"{'never (20 s)' if t == float('inf') else f'{t:.1f} s'}")
    print(f"estimator.bias_time_constant_s {cfg.estimator.bias_time_constant_s:g} s (0: no "
          "bias observer); the trade-offs of the gains and of the observer are in README")
    e = cfg.estimator
    print(f"estimator.dead_time_adapt {str(e.dead_time_adapt).lower()} (max "
          f"{e.dead_time_adapt_max_s:g} s); the rows 'observer on' switch it on in the daemon")
    if args.sweep:
        sweep_lines(cfg)
    print(f"({time.perf_counter() - wall:.1f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
