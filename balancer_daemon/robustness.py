"""How the daemon fares on rigs that differ from what its config says (lock-step).

The daemon runs with one config; each row of :data:`VARIANTS` builds the simulated rig from
that config with some differences the daemon is not told about (a plant config, as
``balancer sim --plant-config`` does).  :func:`robustness_table` runs the step and the hold
scenarios on each and :func:`format_table` prints the Markdown table the README shows
(``make robustness`` regenerates it).

A composition on top of :mod:`.simulation`; nothing here is on the daemon's path.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .loop_model import first_loss_s
from .model import per_axis
from .sim.scenarios import get_scenario
from .simulation import run_lockstep, score

__all__ = ["Variant", "VARIANTS", "FINER_SENSORS", "DECLARED_BACKLASH", "DEAD_TIME_ADAPT", "robustness_row", "robustness_table",
           "level_offset_removal_s", "format_table", "simulated_delay_margin_s",
           "small_signal_delay_margin_s", "nudge_grows", "check_range",
           "tradeoff", "format_tradeoff", "design_check", "parse_range"]


@dataclass(frozen=True)
class Variant:
    """A rig difference: ``plant(cfg)`` is the rig, ``daemon(cfg)`` what the daemon believes.

    Attributes
    ----------
    name : str
    plant : dict
        Dotted overrides of the daemon's config that make the simulated rig (values may be
        callables of the config, for "2x" differences).
    declared : bool
        The daemon is told too (a finer sensor is declared in its config).
    daemon : dict
        Dotted overrides of the daemon's own settings only (an observer switched on).
    """

    name: str
    plant: dict
    declared: bool = False
    daemon: dict = dataclasses.field(default_factory=dict)

    def configs(self, cfg):
        over = {k: (v(cfg) if callable(v) else v) for k, v in self.plant.items()}
        plant = cfg.replace(**over)
        daemon = plant if self.declared else cfg
        return (daemon.replace(**self.daemon) if self.daemon else daemon), plant


def _lag(k: float):
    return lambda cfg: [k * v for v in per_axis(cfg.servo.time_constant_s)]


def _plus(dotted: str, dv: float):
    sec, key = dotted.split(".")
    return lambda cfg: getattr(getattr(cfg, sec), key) + dv


VARIANTS: tuple[Variant, ...] = (
    Variant("the reference rig", {}),
    Variant("+30 ms dead time", {"servo.dead_time_s": _plus("servo.dead_time_s", 0.03)}),
    Variant("+60 ms dead time", {"servo.dead_time_s": _plus("servo.dead_time_s", 0.06)}),
    Variant("servo lag 2x", {"servo.time_constant_s": _lag(2.0)}),
    Variant("plate 0.02 rad off level", {"servo.zero_offset_rad": [0.02, 0.02]}),
    Variant("0.5 mm sensor noise", {"sensor.noise_m": 0.0005}),
    Variant("0.015 rad backlash", {"servo.backlash_rad": 0.015}),
    Variant("rolling resistance 3x", {"friction.mu_r": lambda cfg: 3.0 * cfg.friction.mu_r}),
    Variant("all of these at once", {"servo.dead_time_s": _plus("servo.dead_time_s", 0.06),
                                     "servo.time_constant_s": _lag(2.0),
                                     "servo.zero_offset_rad": [0.02, 0.02],
                                     "sensor.noise_m": 0.0005, "servo.backlash_rad": 0.015}),
)

FINER_SENSORS: tuple[Variant, ...] = (
    Variant("0.5 mm grid (declared)", {"sensor.pitch_m": 0.0005}, declared=True),
    Variant("0.1 mm grid (declared)", {"sensor.pitch_m": 0.0001}, declared=True),
)

_PLUS_60 = {"servo.dead_time_s": _plus("servo.dead_time_s", 0.06)}
_ADAPT = {"estimator.dead_time_adapt": True}

#: The online dead-time observer (``estimator.dead_time_adapt``) on, on the rows it is for.
DEAD_TIME_ADAPT: tuple[Variant, ...] = (
    Variant("the reference rig, dead-time observer on", {}, daemon=_ADAPT),
    Variant("+30 ms dead time, observer on",
            {"servo.dead_time_s": _plus("servo.dead_time_s", 0.03)}, daemon=_ADAPT),
    Variant("+60 ms dead time, observer on", _PLUS_60, daemon=_ADAPT),
    Variant("servo lag 2x, observer on", {"servo.time_constant_s": _lag(2.0)}, daemon=_ADAPT),
    Variant("plate 0.02 rad off level, observer on", {"servo.zero_offset_rad": [0.02, 0.02]},
            daemon=_ADAPT),
    Variant("rolling resistance 3x, observer on",
            {"friction.mu_r": lambda cfg: 3.0 * cfg.friction.mu_r}, daemon=_ADAPT),
    Variant("all of these at once, observer on", VARIANTS[-1].plant, daemon=_ADAPT),
)

#: The play declared and taken out of the commands (``controller.backlash_compensation``).
DECLARED_BACKLASH = Variant("0.015 rad backlash (declared, compensated)",
                            {"servo.backlash_rad": 0.015,
                             "controller.backlash_compensation": 1.0}, declared=True)


def robustness_row(cfg, variant: Variant, seed: int | None = None) -> dict:
    """Step and hold figures of the daemon (``cfg``) on the variant's rig."""
    daemon, plant = variant.configs(cfg)
    step = score(daemon, "step", run_lockstep(daemon, "step", seed=seed, plant_cfg=plant))
    hold = score(daemon, "hold", run_lockstep(daemon, "hold", seed=seed, plant_cfg=plant))
    return {"rig": variant.name, "settling_time_s": step["settling_time_s"],
            "overshoot_pct": step["overshoot_pct"], "hold_rms_mm": hold["steady_state_rms_mm"],
            "ball_lost": bool(step["ball_lost"] or hold["ball_lost"])}


def robustness_table(cfg, variants=VARIANTS + FINER_SENSORS + (DECLARED_BACKLASH,) + DEAD_TIME_ADAPT,
                     seed: int | None = None) -> list[dict]:
    return [robustness_row(cfg, v, seed) for v in variants]


def level_offset_removal_s(cfg, offset_rad: float = 0.03, duration_s: float = 20.0) -> float:
    """Seconds until the ball stays within 1 mm of the centre on a plate ``offset_rad`` off
    level that the daemon does not know about (the integral's job); inf if never."""
    plant = cfg.replace(**{"servo.zero_offset_rad": [offset_rad, offset_rad]})
    m = score(cfg, "hold", run_lockstep(cfg, "hold", duration_s=duration_s, plant_cfg=plant))
    v = m["settling_time_s"]
    return math.inf if v is None else float(v)


def format_table(rows: list[dict]) -> str:
    """Markdown: one line per rig."""
    def f(v, fmt):
        return "never" if v is None else fmt.format(v)

    out = ["| the rig differs by | step settling | overshoot | hold RMS | ball lost |",
           "| --- | --- | --- | --- | --- |"]
    for r in rows:
        out.append(f"| {r['rig']} | {f(r['settling_time_s'], '{:.2f} s')} | "
                   f"{f(r['overshoot_pct'], '{:.1f} %')} | {f(r['hold_rms_mm'], '{:.2f} mm')} | "
                   f"{'yes' if r['ball_lost'] else 'no'} |")
    return "\n".join(out)


# --------------------------------------------------------------------------- delay margin

def _keeps_ball(cfg, extra_dead_s: float, lag_ratio: float = 1.0) -> bool:
    """Does the daemon (``cfg``) keep the ball through the step and the hold on a rig with
    ``extra_dead_s`` more servo dead time and ``lag_ratio`` times the lag it believes?"""
    over = {"servo.dead_time_s": cfg.servo.dead_time_s + extra_dead_s}
    if lag_ratio != 1.0:
        over["servo.time_constant_s"] = [lag_ratio * v for v in per_axis(cfg.servo.time_constant_s)]
    plant = cfg.replace(**over)
    for name in ("step", "hold"):
        m = score(cfg, name, run_lockstep(cfg, name, plant_cfg=plant))
        if m["ball_lost"]:
            return False
    return True


#: The small-signal test: the ball starts this far from the centre, at rest (m) ...
NUDGE_M = 0.002
#: ... and is held this long (s).
NUDGE_RUN_S = 8.0


def nudge_grows(cfg, extra_dead_s: float) -> bool:
    """Is a ball nudged :data:`NUDGE_M` off the centre and held for :data:`NUDGE_RUN_S`
    lost on a rig with ``extra_dead_s`` more servo dead time than the daemon (``cfg``)
    believes (its oscillation grew to the plate's edge)?"""
    hold = get_scenario("hold")
    sc = dataclasses.replace(hold, world=dataclasses.replace(
        hold.world, initial=(NUDGE_M, 0.0, 0.0, 0.0), duration_s=NUDGE_RUN_S))
    plant = cfg.replace(**{"servo.dead_time_s": cfg.servo.dead_time_s + extra_dead_s})
    return bool(score(cfg, sc, run_lockstep(cfg, sc, plant_cfg=plant))["ball_lost"])


def small_signal_delay_margin_s(cfg, hi_s: float = 0.30, resolution_s: float = 0.0025) -> float:
    """The least unmodelled dead time (s) at which a ball held near the centre is lost
    (lock-step, :func:`nudge_grows`): the small-signal counterpart of the linear model's
    delay margin (phase margin / crossover) and of
    :func:`~.loop_model.held_delay_margin_s`.  In the quantised loop the oscillation does
    not diverge at the linear limit: the cells, the servo deadband and the bias observer
    shape it, and the ball is lost near it.  Moving balls (:func:`simulated_delay_margin_s`,
    :func:`~.loop_model.moved_delay_margins_s`) are lost at far less: their first swing
    reaches the plate's edge while the loop is still stable.
    """
    return first_loss_s(lambda d: nudge_grows(cfg, d), hi_s, resolution_s)


def simulated_delay_margin_s(cfg, lag_ratio: float = 1.0, hi_s: float = 0.30,
                             resolution_s: float = 0.0025) -> float:
    """The least unmodelled dead time (s) at which the lock-step simulation of the daemon's
    own loop (estimator with its cell update, controller, firmware, servo, plant) loses the
    ball in the step or the hold; ``hi_s`` if it never does up to there.

    A scan upward in 10 ms steps finds the first loss (ball loss is not monotonic in the
    dead time: a rig may lose the ball at 60 ms and keep it at 75), then bisection between
    the last dead time kept and that one, to ``resolution_s``.
    """
    return first_loss_s(lambda d: not _keeps_ball(cfg, d, lag_ratio), hi_s, resolution_s)


def check_range(cfg, dead_range_s=(0.0, 0.06), lag_range=(1.0, 2.0), n: int = 3) -> list[dict]:
    """Step/hold figures over a grid of unmodelled dead time and lag ratio (lock-step)."""
    def grid(lo, hi):
        # a degenerate range is one point, not n copies of it
        return [lo] if hi <= lo else [lo + (hi - lo) * i / max(1, n - 1) for i in range(n)]

    rows = []
    for dead in grid(*dead_range_s):
        for lag in grid(*lag_range):
            v = Variant(f"+{dead * 1e3:.0f} ms dead time, lag x{lag:.2f}",
                        {"servo.dead_time_s": _plus("servo.dead_time_s", dead),
                         "servo.time_constant_s": _lag(lag)})
            rows.append(robustness_row(cfg, v))
    return rows


def tradeoff(cfg, scales=(1.0, 0.85, 0.7, 0.55, 0.4)) -> list[dict]:
    """Nominal step against the tolerated dead time as the loop is slowed down.

    ``scale`` divides the loop's time scale: ``kp * s^2``, ``kd * s``, ``ki * s^3`` keep the
    closed-loop shape (the same damping) at ``s`` times the bandwidth.
    """
    c = cfg.controller
    out = []
    for sc in scales:
        g = cfg.replace(**{"controller.kp": c.kp * sc * sc, "controller.kd": c.kd * sc,
                           "controller.ki": c.ki * sc ** 3})
        nominal = robustness_row(g, VARIANTS[0])
        out.append({"scale": sc, "kp": g.controller.kp, "ki": g.controller.ki,
                    "kd": g.controller.kd, "settling_time_s": nominal["settling_time_s"],
                    "overshoot_pct": nominal["overshoot_pct"],
                    "hold_rms_mm": nominal["hold_rms_mm"],
                    "delay_margin_s": simulated_delay_margin_s(g)})
    return out


def format_tradeoff(rows: list[dict]) -> str:
    out = ["| loop speed | kp / ki / kd | nominal step settling / overshoot | hold RMS | "
           "ball lost beyond (unmodelled dead time) |", "| --- | --- | --- | --- | --- |"]
    for r in rows:
        st = "never" if r["settling_time_s"] is None else f"{r['settling_time_s']:.2f} s"
        out.append(f"| x{r['scale']:.2f} | {r['kp']:.1f} / {r['ki']:.1f} / {r['kd']:.1f} | "
                   f"{st} / {r['overshoot_pct']:.1f} % | {r['hold_rms_mm']:.2f} mm | "
                   f"+{r['delay_margin_s'] * 1e3:.0f} ms |")
    return "\n".join(out)


# --------------------------------------------------------------------------- balancer design

def parse_range(text: str, name: str) -> tuple[float, float]:
    """``"LO,HI"`` -> ``(lo, hi)``; ValueError with a one-line reason otherwise."""
    try:
        lo, hi = (float(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"{name} must be LO,HI (two numbers), got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
        raise ValueError(f"{name} must be 0 <= LO <= HI, got {text!r}")
    return lo, hi


def design_check(cfg, kp: float, ki: float, kd: float, linear_delay_margin_s: float,
                 dead_range_s=None, lag_range=None) -> tuple[str, dict]:
    """Check gains on the model the daemon really runs (lock-step: estimator with its cell
    update, controller, firmware, servo, plant) across an uncertainty range.

    Returns the text to print and a JSON-friendly dict: the simulated delay margin (next to
    the linear model's), and the step/hold figures at the corners and middle of the range.
    """
    g = cfg.replace(**{"controller.kp": kp, "controller.ki": ki, "controller.kd": kd})
    dead = dead_range_s or (0.0, 0.0)
    lag = lag_range or (1.0, 1.0)
    worst_lag = lag[1]
    margin = simulated_delay_margin_s(g, lag_ratio=worst_lag)
    small = small_signal_delay_margin_s(g)
    n = 3 if (dead[1] > dead[0] or lag[1] > lag[0]) else 1
    rows = check_range(g, dead, lag, n)
    lost = [r["rig"] for r in rows if r["ball_lost"]]
    lines = [f"checked on the lock-step simulation of this daemon (cell update included), "
             f"unmodelled dead time {dead[0] * 1e3:.0f}-{dead[1] * 1e3:.0f} ms, lag x{lag[0]:g}-"
             f"x{lag[1]:g}:",
             f"  delay margin: the linear model says {linear_delay_margin_s * 1e3:.0f} ms (small "
             f"signal); simulated, a ball held near the centre is lost at +{small * 1e3:.0f} ms, "
             f"the planned 30 mm step or the released ball at +{margin * 1e3:.0f} ms "
             f"(lag x{worst_lag:g}): plan with the latter",
             format_table(rows)]
    lines.append("  ball kept across the whole range" if not lost else
                 "  BALL LOST at: " + "; ".join(lost))
    return "\n".join(lines), {"simulated_delay_margin_s": margin,
                              "small_signal_delay_margin_s": small, "range_rows": rows,
                              "ball_lost_anywhere": bool(lost)}
