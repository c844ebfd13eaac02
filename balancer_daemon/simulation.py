"""The daemon's very loop against the simulated rig, scored on the TRUE ball position.

A composition root, like ``daemon.py``: it puts the loop, the runner and the link on one
side of a cable and the simulated rig (``sim/``) on the other.  ``sim/`` itself never
imports the controller side; the world of each scenario (initial ball, kicks) is
an entry of the registry :data:`balancer_daemon.sim.scenarios.SCENARIOS`, which also names
the trajectory the daemon follows (built here) and the scoring (:mod:`.sim.metrics`).

Two ways to connect, both through the link code the rig uses:

* ``lockstep``: virtual clock, in-process cable (:mod:`.loopback`), deterministic, as fast
  as the CPU allows;
* ``realtime``: the simulated rig runs in its own process behind a pty
  (``balancer simrig``), the daemon runs from the real clock over the pty path, exactly as
  ``balancer run --port PATH`` does on hardware.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from . import trajectories as tr
from .clock import MonotonicClock, VirtualClock
from .gc_idle import IdleCollector
from .link import Link
from .loop import ControlLoop
from .runner import Runner, wait_options
from .sim import metrics as M
from .sim.loopback import LockstepRig
from .sim.scenarios import SCENARIOS, Scenario, get_scenario
from .telemetry import read_truth

__all__ = ["Scenario", "SCENARIOS", "RunResult", "run_lockstep", "run_realtime", "score",
           "trajectory_of", "run_scenario_command", "run_demo_command", "format_summary"]



def trajectory_of(scenario: Scenario | str, cfg=None) -> tr.Trajectory:
    """A fresh trajectory object for a registry entry (what the daemon follows); ``cfg``
    gives planned shapes (``limits="rig"``) the rig's limits."""
    spec = get_scenario(scenario).trajectory
    return tr.build(spec.kind, spec.args, cfg)


@dataclass
class RunResult:
    scenario: str
    records: list
    truth: list            # (t, x, y) true ball position per tick
    refs: list             # (x_ref, y_ref) per tick
    ticks: int
    deadline_misses: int
    wall_s: float
    sim_s: float
    fell_off_at: float | None
    events: list = field(default_factory=list)
    transitions: list = field(default_factory=list)
    link: object = None        # the daemon's link (its counters), after the run
    sim: object = None         # lock-step: the LockstepRig (firmware, cable, faults)
    rig_stats: dict = field(default_factory=dict)   # latency as the rig saw it, fault counts
    run_stats: object = None   # the runner's RunStats (frame / timeout ticks, coalesced)

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf


# --------------------------------------------------------------------------- lock-step

def run_lockstep(cfg, scenario: Scenario | str, duration_s: float | None = None,
                 seed: int | None = None, loop_factory: Callable | None = None,
                 progress: Callable[[float, float], None] | None = None,
                 firmware_kind: str = "python", faults=None,
                 record_frames: bool = False, plant_cfg=None) -> RunResult:
    """Run a scenario in virtual time: firmware, cable, link, runner, loop — no sleeping.

    ``cfg`` is what the daemon believes; ``plant_cfg`` how the simulated rig is (``cfg`` by
    default).

    The sensor is the clock here too: the virtual clock jumps to the moment the next bytes
    reach the host (the line's baud rate and latency included, see :mod:`.sim.wire`) or
    to the runner's frame timeout, whichever comes first, and the runner ticks on each
    BALL frame (:meth:`Runner.service`), exactly as :meth:`Runner.run` does in real time.

    ``progress(sim_t, duration)``, if given, is called about every simulated 10 s.
    ``firmware_kind``: ``"python"`` (the emulator) or ``"native"`` (the C firmware core).
    ``faults`` (a :class:`~.sim.faults.FaultPlan`) act on the cable and the rig;
    ``record_frames`` keeps what the firmware sent and received (``result.sim.sent`` /
    ``received``).
    """
    sc = get_scenario(scenario)
    duration = sc.duration_s if duration_s is None else duration_s
    plant_cfg = cfg if plant_cfg is None else plant_cfg
    seed = plant_cfg.sim.seed if seed is None else seed
    period = 1.0 / cfg.controller.rate_hz
    clock = VirtualClock(0.0)
    rig = LockstepRig(plant_cfg, sc.world, clock.now, seed=seed, faults=faults,
                      record_frames=record_frames, firmware_kind=firmware_kind)
    link = Link.from_config(cfg.serial, "loop://simulated-rig", clock=clock, opener=rig.opener)
    loop = (loop_factory or ControlLoop)(cfg, trajectory_of(sc, cfg), t0=0.0)
    runner = Runner(loop, link, clock, period)
    rig.boot(0.0)
    records, truth, refs = [], [], []
    wall_clock = MonotonicClock()
    wall0 = wall_clock.now()
    next_progress = 10.0
    t = 0.0
    while True:
        due = runner.due_s if runner.due_s is not None else t
        t = rig.next_to_host_s(limit=min(due, duration))
        if t >= duration:
            break
        if progress is not None and t >= next_progress:
            progress(t, duration)
            next_progress += 10.0
        clock.sleep_until(t)
        rig.advance(t)
        rec = runner.service(t)
        if rec is None:
            continue
        x, y = rig.rig.truth[0], rig.rig.truth[1]
        records.append(rec)
        truth.append((t, x, y))
        refs.append((rec.x_ref, rec.y_ref))
    rig.advance_firmware(duration)
    wall = wall_clock.now() - wall0
    return RunResult(sc.name, records, truth, refs, runner.stats.ticks,
                     runner.stats.deadline_misses, wall, duration, rig.rig.fell_off_at,
                     events=list(runner.events), transitions=list(loop.supervisor.transitions),
                     link=link, sim=rig, rig_stats=_rig_stats(rig.firmware, rig.injector),
                     run_stats=runner.stats)


def _rig_stats(firmware, injector) -> dict:
    """What the rig saw: frame-to-command latency, unanswered frames, the faults it made."""
    out = firmware.latency.summary()
    if injector is not None:
        out["faults"] = injector.plan.describe()
        out["faults_injected"] = dataclasses.asdict(injector.counts)
    return out


# --------------------------------------------------------------------------- real time

def run_realtime(cfg, scenario: Scenario | str, duration_s: float | None = None,
                 seed: int | None = None, lead_s: float = 1.0,
                 firmware_kind: str = "python", faults: str | None = None,
                 plant_cfg=None) -> RunResult:
    """Run a scenario in real time: ``balancer simrig`` in a child process behind a pty,
    the daemon loop in this one over the pty path, both on CLOCK_MONOTONIC.  The rig gets
    ``plant_cfg`` (how the rig is; this very ``cfg`` by default), the daemon ``cfg`` (what
    it believes); ``faults`` is a fault SPEC for the rig (see :mod:`.sim.faults`)."""
    sc = get_scenario(scenario)
    duration = sc.duration_s if duration_s is None else duration_s
    seed = cfg.sim.seed if seed is None else seed
    with tempfile.TemporaryDirectory(prefix="balancer-sim-") as tmp:
        link_path = Path(tmp) / "rig"
        truth_path = Path(tmp) / "truth.csv"
        stats_path = Path(tmp) / "rig.json"
        clock = MonotonicClock()
        epoch = clock.now() + lead_s            # scenario t = 0 for both processes
        cmd = [sys.executable, "-m", "balancer_daemon.cli", "simrig", "--link", str(link_path),
               "--scenario", sc.name, "--seed", str(seed), "--truth", str(truth_path),
               "--epoch", repr(epoch), "--duration", repr(duration + lead_s + 1.0),
               "--firmware", firmware_kind, "--stats", str(stats_path),
               # the rig gets this very config (with any in-memory overrides), not a file's
               "--config", str(_write_config(cfg if plant_cfg is None else plant_cfg,
                                             Path(tmp) / "rig.yaml"))]
        if faults:
            cmd += ["--faults", faults]
        child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            _wait_for(link_path, child, clock, timeout_s=15.0)
            link = Link.from_config(cfg.serial, str(link_path), clock=clock)
            loop = ControlLoop(cfg, trajectory_of(sc, cfg), t0=epoch)
            records: list = []
            runner = Runner(loop, link, clock, 1.0 / cfg.controller.rate_hz,
                            on_record=records.append, **wait_options(cfg))
            # handshake and level before the scenario starts, then the scored part
            runner.run(duration_s=max(0.0, epoch - clock.now()))
            warm = len(records)
            runner.stats = type(runner.stats)()
            wall0 = clock.now()
            stats = _run_collected(runner, duration, cfg.daemon.gc_in_idle)
            wall = clock.now() - wall0
            link.level_and_close()
        finally:
            if child.poll() is None:
                child.send_signal(signal.SIGTERM)
            try:
                _, err = child.communicate(timeout=10.0)
            except subprocess.TimeoutExpired:
                child.kill()
                _, err = child.communicate()
        if not truth_path.exists():
            raise RuntimeError("the simulated rig wrote no truth file: " + (err or "").strip()[-500:])
        truth_rows = read_truth(truth_path, epoch)
        rig_stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
        rig_stats.pop("fell_off_at_s", None)        # the truth log says it, in the same time
    records = [dataclasses.replace(r, t=r.t - epoch) for r in records[warm:]]  # scenario time
    truth = _resample_truth(truth_rows, [r.t for r in records])
    refs = [(r.x_ref, r.y_ref) for r in records]
    fell = next((float(row[3]) - epoch for row in truth_rows if row[3]), None)
    return RunResult(sc.name, records, truth, refs, stats.ticks, stats.deadline_misses, wall,
                     duration, fell, events=list(runner.events),
                     transitions=list(loop.supervisor.transitions), link=link,
                     rig_stats=rig_stats, run_stats=stats)


def _run_collected(runner, duration_s: float, gc_in_idle: bool):
    """``runner.run(duration_s)``, with the daemon's garbage-collection policy."""
    if not gc_in_idle:
        return runner.run(duration_s=duration_s)
    collector = IdleCollector()
    collector.start()
    runner.idle = collector.collect
    try:
        return runner.run(duration_s=duration_s)
    finally:
        runner.idle = None
        collector.stop()


def _write_config(cfg, path: Path) -> Path:
    """``cfg`` as a YAML file that loads back to the same config."""
    import yaml

    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    # the config's sections only (not where it came from)
    data = {f.name: plain(dataclasses.asdict(getattr(cfg, f.name)))
            for f in dataclasses.fields(cfg) if dataclasses.is_dataclass(getattr(cfg, f.name))}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _wait_for(path: Path, child: subprocess.Popen, clock: MonotonicClock, timeout_s: float) -> None:
    deadline = clock.now() + timeout_s
    while not path.exists():
        if child.poll() is not None:
            err = child.stderr.read() if child.stderr else ""
            raise RuntimeError(f"balancer simrig exited early: {err.strip()[-500:]}")
        now = clock.now()
        if now > deadline:
            raise RuntimeError("balancer simrig did not create its pty in time")
        clock.sleep_until(now + 0.01)


def _resample_truth(rows: list[tuple], times: list[float]) -> list[tuple[float, float, float]]:
    """Linear interpolation of the rig's truth log at the host's tick times."""
    out, j = [], 0
    for t in times:
        while j + 1 < len(rows) and rows[j + 1][0] < t:
            j += 1
        if j + 1 >= len(rows):
            _, x, y, _f = rows[-1]
        else:
            t0, x0, y0, _ = rows[j]
            t1, x1, y1, _ = rows[j + 1]
            w = 0.0 if t1 == t0 else min(1.0, max(0.0, (t - t0) / (t1 - t0)))
            x, y = x0 + w * (x1 - x0), y0 + w * (y1 - y0)
        out.append((t, x, y))
    return out


# --------------------------------------------------------------------------- scoring

def score(cfg, sc: Scenario | str, result: RunResult) -> dict:
    """The JSON metrics of a run (SI, mm where named), from the TRUE ball position.

    The scenario's own figures come from its scoring in :mod:`.sim.metrics`; the rest
    (largest command, ball lost, timing) from the run's records.
    """
    sc = get_scenario(sc)
    out = {
        "scenario": sc.name,
        "settling_time_s": None,
        "overshoot_pct": None,
        "steady_state_rms_mm": None,
        "tracking_rms_mm": None,
        "max_deviation_mm": None,
        "max_abs_phi_rad": max((max(abs(r.phi_x), abs(r.phi_y)) for r in result.records
                                if math.isfinite(r.phi_x) and math.isfinite(r.phi_y)), default=0.0),
        "ball_lost": result.fell_off_at is not None or any(
            "BALL_LOST" in str(tr_[2]) for tr_ in result.transitions),
        "fell_off_at_s": result.fell_off_at,
        "ticks": result.ticks,
        "deadline_misses": result.deadline_misses,
        "wall_s": round(result.wall_s, 4),
        "realtime_factor": round(result.realtime_factor, 2) if math.isfinite(result.realtime_factor) else None,
    }
    out.update(M.score_truth(sc, result.truth, result.refs))
    out.update(result.rig_stats)
    rs = result.run_stats
    if rs is not None:
        out["frame_ticks"], out["timeout_ticks"] = rs.frame_ticks, rs.timeout_ticks
        out["coalesced_frames"] = rs.coalesced
        h = rs.response
        if h.n:     # real time: the host's own part (port readable -> command written)
            out["host_response_ms_p50"] = round(h.quantile(0.5) * 1e3, 3)
            out["host_response_ms_p99"] = round(h.quantile(0.99) * 1e3, 3)
            out["host_response_ms_max"] = round(h.max_s * 1e3, 3)
    return out


def format_summary(m: dict) -> str:
    def f(key, unit="", fmt="{:.3f}"):
        v = m.get(key)
        return None if v is None else f"{key} {fmt.format(v)}{unit}"

    parts = [f("settling_time_s", " s"), f("overshoot_pct", " %", "{:.2f}"),
             f("steady_state_rms_mm", " mm"), f("tracking_rms_mm", " mm"),
             f("max_deviation_mm", " mm", "{:.2f}"), f("max_abs_phi_rad", " rad")]
    if m.get("kick_resettle_s") is not None:
        parts.append("kick_resettle_s " + ", ".join("never" if v is None else f"{v:.3f}"
                                                      for v in m["kick_resettle_s"]))
    lines = [f"scenario {m['scenario']}: " + "; ".join(p for p in parts if p),
             f"  ball_lost {str(m['ball_lost']).lower()}; ticks {m['ticks']}; deadline_misses "
             f"{m['deadline_misses']}; wall {m['wall_s']:.2f} s; realtime_factor "
             f"{m['realtime_factor']}"]
    return "\n".join(lines)


# --------------------------------------------------------------------------- commands

def _progress(sim_t: float, duration: float) -> None:
    print(f"  ... {sim_t:.0f} of {duration:.0f} simulated s", file=sys.stderr, flush=True)


def _run(cfg, name: "str | Scenario", mode: str, duration, seed, plant_cfg=None,
         firmware_kind: str = "python", faults: str | None = None):
    from .sim.faults import parse_faults

    plan = parse_faults(faults)          # a bad SPEC is a usage error before anything runs
    if mode == "lockstep":
        long_run = (duration or get_scenario(name).duration_s) >= 60.0
        return run_lockstep(cfg, name, duration, seed, progress=_progress if long_run else None,
                            firmware_kind=firmware_kind, faults=plan, plant_cfg=plant_cfg)
    return run_realtime(cfg, name, duration, seed, firmware_kind=firmware_kind, faults=faults,
                        plant_cfg=plant_cfg)


def _plant(args):
    """The ``--plant-config`` of a command, loaded (None: the simulated rig is the config)."""
    from .config import load_config

    path = getattr(args, "plant_config", None)
    return load_config(path) if path else None


def _sized(cfg, args, text=None):
    """The scenario of ``args``, resized by its size options (balancer_daemon.sizing); what
    was resized is said on ``text`` (default stdout)."""
    from .sizing import size_options, size_scenario

    sc, notes = size_scenario(args.scenario, cfg, **size_options(args))
    if getattr(args, "mode", "lockstep") == "realtime" and sc.world != get_scenario(args.scenario).world:
        # the simulated rig in its own process builds the registry's world by name
        notes.append("realtime: the simulated rig starts the ball where the registry's "
                     f"{sc.name} does; the daemon first brings it to the start")
    for n in notes:
        print(f"  {n}", file=text or sys.stdout)
    return sc


def _outputs(cfg, result: RunResult, metrics: dict, json_path=None, csv_path=None, plot_path=None):
    """Write what was asked for ('-': stdout); a path that fails now rescues its data into
    the temporary directory and says where (the paths were checked before the run)."""
    from .outputs import write_csv_output, write_json_output, write_or_rescue
    from .telemetry import plot_run

    def say(line: str) -> None:
        print(f"balancer: {line}", file=sys.stderr)

    if json_path:
        write_json_output(str(json_path), metrics, say)
    if csv_path:
        extra = [{"x_true": s[1], "y_true": s[2]} for s in result.truth]
        write_csv_output(str(csv_path), result.records, say, extra)
    if plot_path:
        from .telemetry import describe_metrics

        kicks = [(tk, f"kick {math.hypot(dvx, dvy):.2f} m/s") for tk, dvx, dvy in
                 SCENARIOS[result.scenario].kicks] if result.scenario in SCENARIOS else []
        title = f"{result.scenario} (simulated): {describe_metrics(metrics)}"
        write_or_rescue(str(plot_path), "plot" + Path(plot_path).suffix,
                        lambda p: plot_run(p, result.records, result.truth, title=title,
                                           plate_half_m=cfg.rig.L / 2,
                                           phi_limit_rad=cfg.limits.phi_max, marks=kicks,
                                           servo_limit_rad=cfg.servo.angle_max_rad), say)


def run_scenario_command(cfg, args) -> int:
    """``balancer sim``."""
    from .errors import UsageError

    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    from .sim.native_firmware import NativeFirmwareError

    text = sys.stderr if "-" in (args.json, args.csv) else sys.stdout  # stdout carries data
    sc = _sized(cfg, args, text)
    plant = _plant(args)
    try:
        result = _run(cfg, sc, args.mode, args.duration, args.seed, plant,
                      getattr(args, "firmware", "python"), getattr(args, "faults", None))
    except NativeFirmwareError as exc:
        raise UsageError(str(exc)) from None
    metrics = score(cfg, sc, result)
    if plant is not None:
        print(f"simulated rig: {plant.source}; the daemon believes {cfg.source}", file=text)
    print(format_summary(metrics), file=text)
    _outputs(cfg, result, metrics, args.json, args.csv, args.plot)
    for what, path in (("metrics", args.json), ("telemetry", args.csv), ("plot", args.plot)):
        if path and path != "-":
            print(f"  {what}: {path}", file=text)
    return 0


def run_demo_command(cfg, args) -> int:
    """``balancer demo`` (``make demo``): step and circle over a pty in real time, with plots."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print("balancer demo: the daemon loop against the simulated rig over a pty, in real time")
    for name, default_s in (("step", 4.0), ("circle", 5.0)):
        duration = args.duration or default_s
        print(f"- {name}: {duration:.0f} s of real time ...", flush=True)
        result = _run(cfg, name, "realtime", duration, None)
        metrics = score(cfg, name, result)
        _outputs(cfg, result, metrics, out / f"{name}.json", out / f"{name}.csv", out / f"{name}.png")
        print(format_summary(metrics))
        print(f"  plot: {out / (name + '.png')}   metrics: {out / (name + '.json')}")
    return 0


# --------------------------------------------------------------------------- identify

def identify_lockstep(cfg, plant_cfg=None, settings=None, seed: int | None = None,
                      initial=(0.0, 0.0, 0.0, 0.0), max_s: float = 120.0):
    """Run ``balancer identify``'s experiment in virtual time against the simulated rig
    built from ``plant_cfg`` (how the rig is; ``cfg`` by default), the experiment believing
    ``cfg``; driven as :func:`run_lockstep` drives the daemon (the same rig, cable, link and
    runner).  Returns the finished :class:`~.identify.IdentifyLoop` and the simulated rig."""
    from .identify import IdentifyLoop, IdentifySettings
    from .sim.scenarios import World

    plant_cfg = cfg if plant_cfg is None else plant_cfg
    seed = plant_cfg.sim.seed if seed is None else seed
    clock = VirtualClock(0.0)
    rig = LockstepRig(plant_cfg, World("identify", max_s, initial=tuple(initial)), clock.now,
                      seed=seed)
    link = Link.from_config(cfg.serial, "loop://simulated-rig", clock=clock, opener=rig.opener)
    loop = IdentifyLoop(cfg, settings or IdentifySettings(seed=seed))
    runner = Runner(loop, link, clock, 1.0 / cfg.controller.rate_hz)
    rig.boot(0.0)
    t = 0.0
    while not loop.done:
        due = runner.due_s if runner.due_s is not None else t
        t = rig.next_to_host_s(limit=min(due, max_s))
        if t >= max_s:
            break
        clock.sleep_until(t)
        rig.advance(t)
        runner.service(t)
    return loop, rig.rig
