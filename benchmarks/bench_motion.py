"""Moves at the rig's limits (issue 14): each figure against its target and the computed limit.

Lock-step, metrics from the simulator's true ball position.  The limit of a step is the
rig's least rest-to-rest time at the servo's slew (``balancer model --move-mm``: the
planner's closed form at ``a_max``, ``jerk_max``), shown with the ratio measured / limit.

    python benchmarks/bench_motion.py [--quick]      (--quick: reference rig only)
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import statistics
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.config import load_config, parse_config  # noqa: E402
from balancer_daemon.model import RigLimits  # noqa: E402
from balancer_daemon.planner import MoveLimits, min_move_time_s, rest_to_rest, time_to_band_s  # noqa: E402
from balancer_daemon.sim.scenarios import SCENARIOS, TrajectorySpec  # noqa: E402
from balancer_daemon.simulation import run_lockstep, score  # noqa: E402
from balancer_daemon.sizing import size_scenario  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"

#: The two other rigs: a larger plate (L = 150 mm, lever 140 mm) and a smaller pinion (50 mm).
OTHER_RIGS = {
    "larger plate (L 150 mm)": {"rig": {"L": 0.15, "OS": 0.01, "m_platform": 0.2},
                                "limits": {"x_max": 0.075}},
    "smaller pinion (r_p 50 mm)": {"rig": {"r_p": 0.05}},
}


def line(name: str, value, target: str, ok: bool, limit: str = "") -> None:
    shown = "n/a" if value is None else (f"{value:.4g}" if isinstance(value, float) else str(value))
    print(f"  {name:<40} {shown:>9}   target {target:<9} {'MET' if ok else 'MISSED':<7} {limit}")


def limits_of(cfg, distance_m: float) -> tuple[float, float]:
    """``(least move time, least time in band)`` at the slew, s."""
    rl = RigLimits.from_config(cfg)
    lim = MoveLimits(rl.accel_max_m_s2, rl.jerk_max_m_s3)
    prof = rest_to_rest(0.0, distance_m, lim)
    return min_move_time_s(distance_m, lim), time_to_band_s(prof, max(0.02 * distance_m, 0.001))


def planned_step(cfg):
    """The registry's 0 -> 30 mm step as a planned move (whatever the registry's shape)."""
    sc = SCENARIOS["step"]
    args = dict(sc.trajectory.args)
    args.pop("shape_s", None)
    args["limits"] = "rig"
    return dataclasses.replace(sc, trajectory=TrajectorySpec("Step", args))


def step_lines(cfg, label: str, sc, distance_m: float, settle_target: float, ratio_target=None):
    m = score(cfg, sc, run_lockstep(cfg, sc))
    T, Tb = limits_of(cfg, distance_m)
    st = m["settling_time_s"]
    ok = st is not None and st <= settle_target
    ratio = "" if st is None else f"limit {T:.3f} s (in band {Tb:.3f} s): {st / T:.2f}x"
    line(f"{label} settling_time_s", st, f"<= {settle_target:.3g}", ok, ratio)
    line(f"{label} overshoot_pct", m["overshoot_pct"], "<= 2", m["overshoot_pct"] <= 2.0)
    return m


def other_rig(base: dict, change: dict):
    data = copy.deepcopy(base)
    for sec, vals in change.items():
        data[sec].update(vals)
    return parse_config(data, "bench rig")


#: Unmodelled dead time of the robustness check, s: the plant's sensor reports this much later
#: than the daemon's config says (12 more scans), so the daemon predicts across too little.
EXTRA_DEAD_S = 0.060


def dead_time_lines(cfg) -> None:
    """The same moves on a rig with ``EXTRA_DEAD_S`` of unmodelled dead time (the plant's
    config has the longer sensor latency, the daemon keeps its own)."""
    from balancer_daemon.loop import ControlLoop

    extra = int(round(EXTRA_DEAD_S * cfg.sensor.scan_rate_hz))
    plant = cfg.replace(**{"sensor.latency_scans": cfg.sensor.latency_scans + extra})
    big, _ = size_scenario("step", cfg, amplitude_m=0.080)
    print(f"+{EXTRA_DEAD_S * 1e3:.0f} ms unmodelled dead time (the plant's sensor {extra} scans "
          "later than configured), same gains")
    for name, sc in (("step 30 mm", planned_step(cfg)), ("step 80 mm", big), ("hold", "hold"),
                     ("circle", "circle"), ("disturbance", "disturbance")):
        m = score(plant, sc, run_lockstep(plant, sc, loop_factory=lambda _c, tr_, t0=0.0:
                                          ControlLoop(cfg, tr_, t0)))
        fig = m["settling_time_s"] if m["settling_time_s"] is not None else m["steady_state_rms_mm"]
        what = "settling s" if m["settling_time_s"] is not None else "steady RMS mm"
        line(f"  {name} ball_lost", m["ball_lost"], "false", not m["ball_lost"], f"{what} {fig:.3g}")


def kick_sweep_lines(cfg) -> None:
    """The disturbance scenario off the beams: hold targets 0, 0.7 and 1.3 mm, kicks of
    0.1 m/s along +x, -x, +y and the diagonal, two each (the registry's sits on a beam)."""
    from balancer_daemon.sim.scenarios import Scenario, TrajectorySpec, World

    peaks, resettles = [], []
    for tx in (0.0, 0.0007, 0.0013):
        for dvx, dvy in ((0.1, 0.0), (-0.1, 0.0), (0.0, 0.1), (0.07, 0.07)):
            sc = Scenario(World("disturbance", 6.0, kicks=((2.0, dvx, dvy), (4.0, dvx, dvy))),
                          TrajectorySpec("Hold", {"x": tx, "y": 0.0}), "kicks")
            m = score(cfg, sc, run_lockstep(cfg, sc))
            peaks.append(m["max_deviation_mm"])
            resettles += [math.inf if v is None else v for v in m["kick_resettle_s"]]
    met = sum(v <= 0.45 for v in resettles)
    line("12 kick runs: peak mean / max, mm", statistics.mean(peaks), "<= 11.8",
         max(peaks) <= 11.8, f"max {max(peaks):.2f}")
    line("24 kicks: resettle median, s", statistics.median(resettles), "<= 0.45",
         met == len(resettles), f"{met} of {len(resettles)} within 0.45 s")


#: Planned moves of the +60 ms sweep: (start, end), m.
DEAD_TIME_MOVES = (((-0.04, 0.0), (0.04, 0.0)), ((0.04, 0.0), (-0.04, 0.0)),
                   ((0.0, -0.04), (0.0, 0.04)), ((0.0, 0.04), (0.0, -0.04)),
                   ((-0.035, 0.0), (0.035, 0.0)), ((-0.03, -0.03), (0.03, 0.03)),
                   ((0.0, 0.0), (0.03, 0.0)), ((0.0, 0.0), (-0.03, 0.0)))


#: More planned moves for the wider sweep: 80-90 mm in other directions, diagonals the other
#: way, 30 mm from the centre along -y and the diagonal, 60 mm from off-centre, m.
WIDER_MOVES = (((-0.04, -0.02), (0.04, 0.02)), ((0.04, -0.02), (-0.04, 0.02)),
               ((0.02, 0.04), (-0.02, -0.04)), ((0.03, -0.03), (-0.03, 0.03)),
               ((-0.03, 0.03), (0.03, -0.03)), ((0.03, 0.03), (-0.03, -0.03)),
               ((-0.03, 0.0), (0.03, 0.0)), ((0.0, 0.03), (0.0, -0.03)),
               ((0.0, 0.0), (0.0, -0.03)), ((0.0, 0.0), (0.0, 0.03)),
               ((0.0, 0.0), (-0.025, -0.025)), ((0.02, 0.0), (-0.04, 0.0)),
               ((-0.035, 0.02), (0.035, -0.02)))


def dead_time_sweep_line(cfg, moves=DEAD_TIME_MOVES, extra_s: float = EXTRA_DEAD_S,
                         label: str = "planned moves") -> None:
    """How many of ``moves`` keep the ball with ``extra_s`` of unmodelled servo dead time."""
    from balancer_daemon.sim.scenarios import Scenario, TrajectorySpec, World

    plant = cfg.replace(**{"servo.dead_time_s": cfg.servo.dead_time_s + extra_s})
    kept = 0
    for (x0, y0), (x1, y1) in moves:
        sc = Scenario(World("step", 5.0, initial=(x0, y0, 0.0, 0.0)),
                      TrajectorySpec("Step", dict(t_step_s=1.0, x0=x0, y0=y0, x1=x1, y1=y1,
                                                  limits="rig")), "step")
        kept += not score(cfg, sc, run_lockstep(cfg, sc, plant_cfg=plant))["ball_lost"]
    n = len(moves)
    line(f"  {n} {label}, servo +{extra_s * 1e3:.0f} ms: ball kept", kept, f"{n}", kept == n)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="reference rig only")
    args = ap.parse_args()
    cfg = load_config(CONFIG)
    print("moves at the rig's limits, lock-step, reference rig (true ball position)")
    s = step_lines(cfg, "step 30 mm", planned_step(cfg), 0.030, 0.38)
    line("step 30 mm steady_state_rms_mm", s["steady_state_rms_mm"], "<= 0.2",
         s["steady_state_rms_mm"] <= 0.2)
    big, _ = size_scenario("step", cfg, amplitude_m=0.080)
    step_lines(cfg, "step 80 mm (-40 -> +40)", big, 0.080, 0.65)
    d = score(cfg, "disturbance", run_lockstep(cfg, "disturbance"))
    line("disturbance max_deviation_mm", d["max_deviation_mm"], "<= 11.8", d["max_deviation_mm"] <= 11.8)
    worst = max((v if v is not None else float("inf")) for v in d["kick_resettle_s"])
    line("disturbance resettle (2 mm), worst kick, s", worst, "<= 0.45", worst <= 0.45)
    h = score(cfg, "hold", run_lockstep(cfg, "hold"))
    line("hold steady_state_rms_mm", h["steady_state_rms_mm"], "<= 0.30", h["steady_state_rms_mm"] <= 0.30)
    c = score(cfg, "circle", run_lockstep(cfg, "circle"))
    line("circle tracking_rms_mm", c["tracking_rms_mm"], "<= 0.31", c["tracking_rms_mm"] <= 0.31)
    kick_sweep_lines(cfg)
    dead_time_lines(cfg)
    dead_time_sweep_line(cfg)
    if args.quick:
        return 0
    for extra in (0.030, EXTRA_DEAD_S):
        dead_time_sweep_line(cfg, DEAD_TIME_MOVES + WIDER_MOVES, extra, "moves (wider)")
    if args.quick:
        return 0
    from balancer_daemon.design import propose_gains

    base = yaml.safe_load(CONFIG.read_text())
    for name, change in OTHER_RIGS.items():
        rig = other_rig(base, change)
        g = propose_gains(rig, 0.5, 2.0)
        rig = rig.replace(**{"controller.kp": g.kp, "controller.ki": g.ki, "controller.kd": g.kd})
        T, _ = limits_of(rig, 0.030)
        print(f"{name}: `balancer design` gains kp {g.kp:.2f}, ki {g.ki:.2f}, kd {g.kd:.2f}")
        step_lines(rig, "  step 30 mm", planned_step(rig), 0.030, 1.3 * T)
    return 0


if __name__ == "__main__":
    sys.exit(main())
