"""The trade-off between the nominal targets and robustness, measured along robustness knobs.

Lock-step, the shipped config as the daemon's belief.  Each knob is moved from its shipped
setting toward "robust"; it changes the daemon only (the rigs are built from the shipped
config, as in ``bench_robustness.py``).  At each point: the reference rig's step (settling,
overshoot) and hold, the nominal targets, and on the rigs of the robustness requirement
(+60 ms dead time, servo lag 2x, plate 0.02 rad off level, 0.5 mm undeclared noise, 0.015 rad
undeclared backlash, all of these at once) the step settling over several targets, the hold
over several releases, and the balls lost.  Prints one Markdown table per knob and draws
them in a PNG (the targets as lines).

    python benchmarks/bench_tradeoff.py [--config FILE] [--knobs speed,process,...]
        [--targets N] [--releases N] [--plot out/tradeoff.png] [--json out/tradeoff.json]

Knobs: ``speed`` (the loop's bandwidth scale ``s``: ``kp s^2, kd s, ki s^3``, the scaling
that keeps the closed loop's shape), ``process`` (``estimator.process_accel_std_m_s2``),
``horizon`` (extra dead time believed by the predictor, ``estimator.dead_time_s``),
``observer`` (``estimator.dead_time_adapt``), ``process_observer`` and ``speed_observer``
(those knobs with the observer on), ``combined`` (the best-looking points together).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_robustness import RELEASES, TARGETS  # noqa: E402

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.model import estimator_dead_time_s  # noqa: E402
from balancer_daemon.robustness import VARIANTS  # noqa: E402
from balancer_daemon.sim.scenarios import TrajectorySpec, get_scenario  # noqa: E402
from balancer_daemon.simulation import run_lockstep, score  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "balancer.yaml"

#: The nominal targets (reference rig): step settling (s), overshoot (%), hold RMS (mm).
NOMINAL_STEP_S, NOMINAL_OVERSHOOT_PCT, NOMINAL_HOLD_MM = 0.6, 3.0, 0.4
#: The robust targets: step settling (s) on every row, hold (mm) with the backlash.
ROBUST_STEP_S, BACKLASH_HOLD_MM = 1.5, 1.0

#: The rigs of the robustness requirement, by their name in :data:`VARIANTS`.
ROBUST_ROWS = ("+60 ms dead time", "servo lag 2x", "plate 0.02 rad off level",
               "0.5 mm sensor noise", "0.015 rad backlash", "all of these at once")
#: Short column names of those rows.
SHORT = {"+60 ms dead time": "+60 ms", "servo lag 2x": "lag 2x",
         "plate 0.02 rad off level": "0.02 rad", "0.5 mm sensor noise": "0.5 mm noise",
         "0.015 rad backlash": "0.015 rad play", "all of these at once": "all at once"}


def _speed(cfg, s):
    c = cfg.controller
    # the loop's time scale divided by s: kp s^2, kd s, ki s^3 (same closed-loop shape)
    return {"controller.kp": c.kp * s * s, "controller.kd": c.kd * s, "controller.ki": c.ki * s ** 3}


def _speed_observer(cfg, s):
    return {**_speed(cfg, s), "estimator.dead_time_adapt": True}


def _horizon(cfg, extra_s):
    return {"estimator.dead_time_s": estimator_dead_time_s(cfg) + extra_s}


#: Combinations of the knobs, by name: the shipped point first, then the points that looked
#: best alone (a slower loop, more process noise, the observer, a longer horizon) together.
COMBINED = {
    "shipped": lambda cfg: {},
    "x0.8 + process 0.2 + observer": lambda cfg: {
        **_speed(cfg, 0.8), "estimator.process_accel_std_m_s2": 0.2,
        "estimator.dead_time_adapt": True},
    "x0.8 + process 0.25 + observer": lambda cfg: {
        **_speed(cfg, 0.8), "estimator.process_accel_std_m_s2": 0.25,
        "estimator.dead_time_adapt": True},
    "x0.8 + horizon +10 ms": lambda cfg: {**_speed(cfg, 0.8), **_horizon(cfg, 0.01)},
    "x1.15 (faster)": lambda cfg: _speed(cfg, 1.15),
}


@dataclasses.dataclass(frozen=True)
class Knob:
    """A robustness knob: ``overrides(cfg, value)`` are the daemon's settings at ``value``;
    ``values[0]`` is the shipped setting, the last the most robust tried."""

    name: str
    label: str
    values: tuple
    overrides: object

    def fmt(self, v) -> str:
        if isinstance(v, bool):
            return "on" if v else "off"
        if isinstance(v, str):
            return v
        if self.name == "horizon":
            return f"+{v * 1e3:.0f} ms"
        return f"x{v:g}" if self.name.startswith("speed") else f"{v:g}"


KNOBS = {k.name: k for k in (
    Knob("speed", "loop bandwidth scale s (kp s^2, kd s, ki s^3)",
         (1.0, 0.9, 0.8, 0.7, 0.6, 0.5), _speed),
    Knob("process", "estimator.process_accel_std_m_s2", (0.1, 0.15, 0.2, 0.25, 0.3, 0.4),
         lambda cfg, v: {"estimator.process_accel_std_m_s2": v}),
    Knob("horizon", "estimator.dead_time_s beyond the declared total",
         (0.0, 0.01, 0.02, 0.03, 0.045, 0.06), _horizon),
    Knob("observer", "estimator.dead_time_adapt", (False, True),
         lambda cfg, v: {"estimator.dead_time_adapt": v}),
    Knob("process_observer", "process_accel_std_m_s2 with estimator.dead_time_adapt on",
         (0.1, 0.2, 0.25, 0.3), lambda cfg, v: {"estimator.process_accel_std_m_s2": v,
                                                "estimator.dead_time_adapt": True}),
    Knob("speed_observer", "bandwidth scale s with estimator.dead_time_adapt on",
         (1.0, 0.8, 0.6), _speed_observer),
    Knob("combined", "knobs together", tuple(COMBINED), lambda cfg, v: COMBINED[v](cfg)),
)}


def _step_sc(st, tx, ty):
    return dataclasses.replace(st, trajectory=TrajectorySpec(
        "Step", {**st.trajectory.args, "x1": tx, "y1": ty}))


def _hold_sc(ho, release):
    return dataclasses.replace(ho, world=dataclasses.replace(ho.world, initial=release))


def _run(daemon, plant, sc) -> dict:
    m = score(daemon, sc, run_lockstep(daemon, sc, plant_cfg=plant))
    t = m["settling_time_s"]
    return {"settle_s": math.inf if t is None else float(t),
            "overshoot_pct": m["overshoot_pct"] or 0.0,
            "rms_mm": m["steady_state_rms_mm"], "lost": bool(m["ball_lost"])}


def measure_rig(daemon, plant, n_targets: int, n_releases: int) -> dict:
    """Steps to the first ``n_targets`` of :data:`TARGETS`, holds of the first ``n_releases``
    of :data:`RELEASES` (the first of each is the registry's step / hold)."""
    st, ho = get_scenario("step"), get_scenario("hold")
    steps = [_run(daemon, plant, _step_sc(st, *t)) for t in TARGETS[:n_targets]]
    holds = [_run(daemon, plant, _hold_sc(ho, r)) for r in RELEASES[:n_releases]]
    s = [r["settle_s"] for r in steps]
    h = [r["rms_mm"] for r in holds if r["rms_mm"] is not None] or [math.inf]
    return {"step_s": steps[0]["settle_s"], "overshoot_pct": steps[0]["overshoot_pct"],
            "hold_mm": holds[0]["rms_mm"] if holds[0]["rms_mm"] is not None else math.inf,
            "step_median_s": statistics.median(s), "step_worst_s": max(s),
            "overshoot_worst_pct": max(r["overshoot_pct"] for r in steps),
            "steps_within": sum(v <= ROBUST_STEP_S for v in s), "steps": len(s),
            "nominal_within": sum(r["settle_s"] <= NOMINAL_STEP_S
                                  and r["overshoot_pct"] <= NOMINAL_OVERSHOOT_PCT for r in steps),
            "hold_median_mm": statistics.median(h), "hold_max_mm": max(h),
            "lost": sum(r["lost"] for r in steps + holds), "runs": len(steps) + len(holds)}


def measure_point(cfg, over: dict, n_targets: int, n_releases: int) -> dict:
    """The reference rig and every :data:`ROBUST_ROWS` rig with the daemon's ``over``."""
    by_name = {v.name: v for v in VARIANTS}
    out = {}
    for name in ("the reference rig",) + ROBUST_ROWS:
        daemon, plant = by_name[name].configs(cfg)
        out[name] = measure_rig(daemon.replace(**over), plant, n_targets, n_releases)
    return out


def declared_lines(cfg, n_targets: int, n_releases: int) -> list[str]:
    """The same rigs with their difference in the daemon's config too (what ``balancer
    identify --write`` gives; the play declared and compensated): one line per rig."""
    by_name = {v.name: v for v in VARIANTS}
    out = []
    for name in ROBUST_ROWS:
        v = by_name[name]
        extra = ({"controller.backlash_compensation": 1.0} if "backlash_rad" in str(v.plant)
                 else {})
        v = dataclasses.replace(v, plant={**v.plant, **extra}, declared=True)
        daemon, plant = v.configs(cfg)
        x = measure_rig(daemon, plant, n_targets, n_releases)
        out.append(f"  {name}, declared: step {_s(x['step_s'])} {x['overshoot_pct']:.1f} % "
                   f"(median {_s(x['step_median_s'])}, {x['steps_within']}/{x['steps']} within "
                   f"{ROBUST_STEP_S:g} s); hold {x['hold_mm']:.2f} mm (median "
                   f"{x['hold_median_mm']:.2f}); lost {x['lost']} of {x['runs']}")
    return out


def nominal_met(ref: dict) -> bool:
    """The nominal targets on the reference rig's registry step and hold."""
    return (ref["step_s"] <= NOMINAL_STEP_S and ref["overshoot_pct"] <= NOMINAL_OVERSHOOT_PCT
            and ref["hold_mm"] <= NOMINAL_HOLD_MM and ref["lost"] == 0)


def robust_met(rows: dict) -> bool:
    """No ball lost, every step within :data:`ROBUST_STEP_S`, the play's hold within 1 mm."""
    ok = all(rows[n]["lost"] == 0 and rows[n]["steps_within"] == rows[n]["steps"]
             for n in ROBUST_ROWS)
    return ok and rows["0.015 rad backlash"]["hold_median_mm"] <= BACKLASH_HOLD_MM


def _s(v: float) -> str:
    return "never" if not math.isfinite(v) else f"{v:.2f} s"


def format_knob(knob: Knob, points: list[tuple]) -> str:
    """Markdown: one line per knob value; ``points`` are ``(value, rows)``."""
    head = ["| " + knob.name + " | reference: step / overshoot / hold (registry) | "
            "reference: worst step, targets within 0.6 s and 3 %, hold median, lost | "
            + " | ".join(SHORT[n] + ": step median (within 1.5 s) / hold median / lost"
                         for n in ROBUST_ROWS) + " | nominal met | robust met |",
            "| --- " * (5 + len(ROBUST_ROWS)) + "|"]
    for value, rows in points:
        r = rows["the reference rig"]
        cells = [f"{knob.fmt(value)}",
                 f"{_s(r['step_s'])} / {r['overshoot_pct']:.1f} % / {r['hold_mm']:.2f} mm",
                 f"{_s(r['step_worst_s'])} ({r['overshoot_worst_pct']:.0f} %), "
                 f"{r['nominal_within']}/{r['steps']}, {r['hold_median_mm']:.2f} mm, "
                 f"{r['lost']}"]
        for n in ROBUST_ROWS:
            x = rows[n]
            cells.append(f"{_s(x['step_median_s'])} ({x['steps_within']}/{x['steps']}) / "
                         f"{x['hold_median_mm']:.2f} mm / {x['lost']}")
        cells += ["yes" if nominal_met(r) else "no", "yes" if robust_met(rows) else "no"]
        head.append("| " + " | ".join(cells) + " |")
    return "\n".join(head)


def format_summary(results: dict) -> str:
    """Markdown: one line per knob point, the figures that decide (the README's table)."""
    out = ["| knob | value | reference: step / overshoot / hold (registry) | reference targets "
           "within 0.6 s, 3 % | balls lost (all rigs) | robust steps within 1.5 s | +60 ms hold "
           "(median) | 0.015 rad play hold (median) | nominal met |",
           "| --- " * 9 + "|"]
    for name, points in results.items():
        knob = KNOBS[name]
        for v, rows in points:
            r = rows["the reference rig"]
            rigs = ("the reference rig",) + ROBUST_ROWS
            lost = sum(rows[n]["lost"] for n in rigs)
            runs = sum(rows[n]["runs"] for n in rigs)
            within = sum(rows[n]["steps_within"] for n in ROBUST_ROWS)
            steps = sum(rows[n]["steps"] for n in ROBUST_ROWS)
            out.append(
                f"| {name} | {knob.fmt(v)} | {_s(r['step_s'])} / {r['overshoot_pct']:.1f} % / "
                f"{r['hold_mm']:.2f} mm | {r['nominal_within']}/{r['steps']} | {lost}/{runs} | "
                f"{within}/{steps} | {rows['+60 ms dead time']['hold_median_mm']:.2f} mm | "
                f"{rows['0.015 rad backlash']['hold_median_mm']:.2f} mm | "
                f"{'yes' if nominal_met(r) else 'no'} |")
    return "\n".join(out)


def plot(results: dict, path: Path) -> None:
    """One column per knob: nominal step, holds, robust rows' step medians, balls lost."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = plt.subplots(4, len(names), figsize=(4.2 * len(names), 12), squeeze=False)
    clip = 4.0   # "never settles" drawn at the scenario's length
    color = {"the reference rig": "0.3", **{n: f"C{i}" for i, n in enumerate(ROBUST_ROWS)}}
    for j, name in enumerate(names):
        knob, points = KNOBS[name], results[name]
        x = list(range(len(points)))
        ticks = [knob.fmt(v) for v, _ in points]

        def col(row, key, pts=points):
            return [min(clip, p[1][row][key]) for p in pts]
        ax = axes[0][j]
        ax.plot(x, col("the reference rig", "step_s"), "o-", label="reference: step (registry)")
        ax.plot(x, col("the reference rig", "step_worst_s"), "s--", label="reference: worst step")
        ax.axhline(NOMINAL_STEP_S, color="k", ls=":", label="nominal target 0.6 s")
        ax.set_ylabel("reference step settling, s")
        ax.set_ylim(0.0, clip)
        ax.set_title(knob.label, fontsize=9)
        ax = axes[1][j]
        ax.semilogy(x, col("the reference rig", "hold_mm"), "o-", label="reference hold")
        ax.semilogy(x, col("0.015 rad backlash", "hold_median_mm"), "^-",
                    label="0.015 rad play hold (median)")
        ax.semilogy(x, col("+60 ms dead time", "hold_median_mm"), "v-",
                    label="+60 ms hold (median)")
        ax.axhline(NOMINAL_HOLD_MM, color="k", ls=":", label="nominal 0.4 mm")
        ax.axhline(BACKLASH_HOLD_MM, color="r", ls=":", label="play 1 mm")
        ax.set_ylabel("hold RMS, mm")
        ax = axes[2][j]
        for n in ROBUST_ROWS:
            ax.plot(x, col(n, "step_median_s"), "o-", color=color[n], label=SHORT[n])
        ax.axhline(ROBUST_STEP_S, color="k", ls=":", label="robust target 1.5 s")
        ax.set_ylabel(f"step settling median, s ({clip:g} = never)")
        ax.set_ylim(0.0, clip * 1.05)
        ax = axes[3][j]
        bottom = [0] * len(points)
        for n in ("the reference rig",) + ROBUST_ROWS:
            v = [p[1][n]["lost"] for p in points]
            ax.bar(x, v, bottom=bottom, color=color[n], label=SHORT.get(n, "reference"))
            bottom = [a + b for a, b in zip(bottom, v)]
        ax.set_ylabel("balls lost (runs)")
        ax.set_ylim(bottom=0.0)
        for ax in axes[:, j]:
            ax.set_xticks(x, ticks)
        if j == 0:
            for ax in axes[:, 0]:
                ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def replay(path: Path, plot_path: str | None) -> int:
    """Tables, verdict and plot of a run saved with ``--json``."""
    saved = json.loads(path.read_text())
    results = {n: [(v, rows) for v, rows in pts] for n, pts in saved.items() if n in KNOBS}
    for name, points in results.items():
        print(f"\n{KNOBS[name].label} (first value: shipped)\n")
        print(format_knob(KNOBS[name], points))
    _verdict(results)
    if plot_path:
        plot(results, Path(plot_path))
        print(f"plot: {plot_path}")
    return 0


def _verdict(results: dict) -> None:
    print("\nsummary\n")
    print(format_summary(results))
    both = [f"{n} {KNOBS[n].fmt(v)}" for n, pts in results.items() for v, rows in pts
            if nominal_met(rows["the reference rig"]) and robust_met(rows)]
    print("\npoints meeting the nominal and the robust targets at once: "
          + (", ".join(both) if both else "none"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--knobs", default="speed,process,horizon,observer,process_observer,speed_observer,"
                                  "combined")
    ap.add_argument("--targets", type=int, default=6, help="step targets per rig (max 6)")
    ap.add_argument("--releases", type=int, default=6, help="hold releases per rig (max 6)")
    ap.add_argument("--plot", default=str(ROOT / "out" / "tradeoff.png"))
    ap.add_argument("--json", default=str(ROOT / "out" / "tradeoff.json"))
    ap.add_argument("--no-declared", dest="declared", action="store_false",
                    help="skip the rigs with their difference declared")
    ap.add_argument("--from-json", default=None, metavar="FILE",
                    help="print the tables and draw the plot of a saved run, no new runs")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.knobs.split(",") if n.strip()]
    bad = [n for n in names if n not in KNOBS]
    if bad:
        print(f"unknown knob {bad[0]!r}; known: {', '.join(KNOBS)}")
        return 2
    if args.from_json:
        return replay(Path(args.from_json), args.plot)
    cfg = load_config(args.config)
    nt, nr = max(1, min(6, args.targets)), max(1, min(6, args.releases))
    print(f"trade-off, lock-step, daemon config {args.config}; {nt} step targets and {nr} "
          f"releases per rig (the first: the registry's); nominal targets step <= "
          f"{NOMINAL_STEP_S} s, <= {NOMINAL_OVERSHOOT_PCT:g} %, hold <= {NOMINAL_HOLD_MM} mm; "
          f"robust: no ball lost, steps <= {ROBUST_STEP_S} s, play hold <= "
          f"{BACKLASH_HOLD_MM:g} mm")
    wall = time.perf_counter()
    results = {}
    for name in names:
        knob = KNOBS[name]
        results[name] = [(v, measure_point(cfg, knob.overrides(cfg, v), nt, nr))
                         for v in knob.values]
        print(f"\n{knob.label} (first value: shipped)\n")
        print(format_knob(knob, results[name]), flush=True)
    _verdict(results)
    if args.declared:
        print("\nthe shipped settings with each difference declared (identify's job):")
        print("\n".join(declared_lines(cfg, nt, nr)))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(
            {n: [[v, rows] for v, rows in pts] for n, pts in results.items()},
            indent=1, default=str))
    if args.plot:
        plot(results, Path(args.plot))
        print(f"plot: {args.plot}")
    print(f"({time.perf_counter() - wall:.1f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
