"""Composition root of the service: the real clock, the serial link, the loop, systemd, signals.

``balancer run --port URL`` lands here.  On the rig the URL is ``/dev/balancer`` (the udev
rule's name for the microcontroller); against the simulated rig it is the pty path
``balancer simrig`` printed.  Nothing below knows which.

What :class:`Service` adds around the :class:`~.runner.Runner`:

* before the loop starts, the port is probed (:mod:`.ports`): each fault is said once at
  WARNING; a missing device or a permission problem is waited for (said again every 10 s),
  anything a retry cannot fix exits with status 2;
* sd_notify (:mod:`.notify`): ``READY=1`` at the first handshake, ``STATUS=`` on every
  supervisor transition and link event, ``WATCHDOG=1`` from the loop's ticks while they run
  on time, ``STOPPING=1`` on the way out;
* the firmware's ``servo_angle_max_rad`` (IDENTIFY) caps every command;
* SIGTERM/SIGINT: LEVEL, flush, exit 0.  SIGHUP: reload the config between two ticks (see
  :mod:`.reload`);
* at stop: the loop's timing and the link's counters.

Times in messages are seconds since the daemon started (its clock starts at 0).

Safety on the way out: the daemon sends LEVEL before closing the port, and the firmware's
own watchdog levels the plate if the daemon dies without a word.
"""

from __future__ import annotations

import ctypes
import logging
import math
import os
import signal
import sys
from collections.abc import Callable
from operator import attrgetter
from pathlib import Path

from .clock import SinceStartClock
from .config import ConfigError, ConfigLocation, load_config
from .control import open_control_server
from .gc_idle import IdleCollector
from .link import Link, LinkEventKind, ProtocolMismatch, open_serial
from .logs import apply_config_level
from .loop import ControlLoop
from .notify import Notifier, WatchdogFeeder, watchdog_period_s
from .ports import PortFault, probe
from .reload import apply_reload
from .runner import Runner, wait_options
from .telemetry import TelemetryBuffer

__all__ = ["build_runner", "run_daemon_command", "Service", "SinceStartClock", "EXIT_USAGE",
           "EXIT_NEVER_REACHED", "REMIND_EVERY_S"]

log = logging.getLogger("balancer.daemon")

EXIT_USAGE = 2
#: A timed run that never completed a handshake with the rig.
EXIT_NEVER_REACHED = 1
#: A port fault that is waited for is said again this often, s.
REMIND_EVERY_S = 10.0
#: How often a missing or forbidden port is tried again, s.
PROBE_EVERY_S = 0.25



def build_runner(cfg, url: str, trajectory=None, clock=None, opener=None, on_tick=None):
    """The production wiring: clock + serial Link(url) + ControlLoop + Runner.

    ``on_tick(record)``, if given, runs after every tick (the watchdog, the control socket).
    """
    clock = clock or SinceStartClock()
    link = Link.from_config(cfg.serial, url, clock=clock, opener=opener)
    loop = ControlLoop(cfg, trajectory, t0=clock.now())
    buffer = TelemetryBuffer(int(cfg.daemon.telemetry_buffer_s * cfg.controller.rate_hz))
    if on_tick is None:
        on_record = buffer.append
    else:
        def on_record(record, _append=buffer.append, _hook=on_tick):
            _append(record)
            _hook(record)
    runner = Runner(loop, link, clock, 1.0 / cfg.controller.rate_hz, on_record=on_record,
                    **wait_options(cfg))
    return runner, buffer


class _ReportingLink:
    """The link as the runner sees it, reporting every event it drains (composition only)."""

    def __init__(self, link: Link, on_event: Callable[[object], None]):
        self._link = link
        self._on_event = on_event
        # the runner's per-tick calls, bound once (through __getattr__ each would be a
        # failed lookup and a forward on every tick)
        self.poll, self.send, self.wait_until = link.poll, link.send, link.wait_until

    def __getattr__(self, name: str):
        return getattr(self._link, name)

    state = property(attrgetter("_link.state"))

    def drain_events(self):
        events = self._link.drain_events()
        for event in events:
            self._on_event(event)
        return events


class _HandOver:
    """An opener that hands the link the port the probe already opened, then opens anew
    (a second open of a USB-CDC board would reset it once more)."""

    def __init__(self, first, opener: Callable[[str, int], object]):
        self._first = first
        self._opener = opener

    def __call__(self, url: str, baudrate: int):
        port, self._first = self._first, None
        return port if port is not None else self._opener(url, baudrate)


class Service:
    """``balancer run``: one daemon, from port probe to the summary at stop.

    Parameters
    ----------
    cfg : Config
    url : str
    trajectory : Trajectory, optional
    clock : clock, optional
        Default :class:`SinceStartClock`.
    notifier : Notifier, optional
        Default: from ``$NOTIFY_SOCKET`` (does nothing without it).
    opener : callable(url, baudrate), optional
        Opens the port; default :func:`~.link.open_serial`.
    env : mapping, optional
        For ``$WATCHDOG_USEC``; default ``os.environ``.
    """

    def __init__(self, cfg, url: str, trajectory=None, clock=None, notifier: Notifier | None = None,
                 opener=None, env=None):
        self.cfg = cfg
        self.url = url
        self.trajectory = trajectory
        self.clock = clock or SinceStartClock()
        self.notifier = notifier if notifier is not None else Notifier(env=env)
        self.opener = opener or open_serial
        self.env = os.environ if env is None else env
        self.stop_requested = False
        self.reload_requested = False
        self.reached_rig = False
        self.angle_limit_rad: float | None = None
        self.runner: Runner | None = None
        self.buffer: TelemetryBuffer | None = None
        self.watchdog: WatchdogFeeder | None = None
        self.control = None      # the control socket's server (docs/CONTROL.md), if any

    # ------------------------------------------------------------------ signals
    def install_signals(self) -> dict:
        """SIGTERM/SIGINT stop, SIGHUP reloads; returns the previous handlers."""
        handlers = {signal.SIGTERM: self._on_stop, signal.SIGINT: self._on_stop,
                    signal.SIGHUP: self._on_hup}
        return {signo: signal.signal(signo, h) for signo, h in handlers.items()}

    def _on_stop(self, _signo, _frame) -> None:
        self.stop_requested = True

    def _on_hup(self, _signo, _frame) -> None:
        self.reload_requested = True  # applied between two ticks, never inside one

    # ------------------------------------------------------------------ before the loop
    def wait_for_port(self, deadline_s: float | None):
        """Probe the port until it opens; None if stopped or ``deadline_s`` passed first.

        Raises
        ------
        PortFault
            A fault no retry can fix (exit status 2).
        """
        said_kind, said_at, first_at = None, -math.inf, self.clock.now()
        while True:
            try:
                return probe(self.url, self.cfg.serial.baudrate, self.opener)
            except PortFault as fault:
                if not fault.retry:
                    raise
                now = self.clock.now()
                if fault.kind != said_kind:
                    log.warning("%s", fault)
                    said_kind, said_at, first_at = fault.kind, now, now
                elif now - said_at >= REMIND_EVERY_S:
                    log.warning("still: %s (%.0f s)", fault, now - first_at)
                    said_at = now
                self.notifier.status(f"waiting for {self.url}: {fault}")
            if self.stop_requested or (deadline_s is not None and self.clock.now() >= deadline_s):
                return None
            self.clock.sleep_until(self.clock.now() + PROBE_EVERY_S)

    # ------------------------------------------------------------------ the loop
    def build(self, port) -> Runner:
        period = 1.0 / self.cfg.controller.rate_hz
        timeout = watchdog_period_s(self.env)
        if timeout is not None and self.notifier.enabled:
            self.watchdog = WatchdogFeeder(self.notifier, timeout, max_gap_s=2.0 * period)
        feeder = self.watchdog
        on_tick = None if feeder is None else (lambda record, _tick=feeder.tick: _tick(record.t))
        runner, buffer = build_runner(self.cfg, self.url, self.trajectory, self.clock,
                                      opener=_HandOver(port, self.opener), on_tick=on_tick)
        runner.link = _ReportingLink(runner.link, self._on_link_event)
        sup = runner.loop.supervisor
        log_transition = sup.on_transition

        def on_transition(t, frm, to, reason):
            if log_transition is not None:
                log_transition(t, frm, to, reason)
            self.notifier.status(f"{to.name}: {reason}")

        sup.on_transition = on_transition
        self.runner, self.buffer = runner, buffer
        self.control = open_control_server(self.cfg, runner)   # live tuning, or None
        if self.control is not None:
            runner.on_tick = self.control.service                # a slice after every tick
        return runner

    def _on_link_event(self, event) -> None:
        runner = self.runner
        kind = getattr(event, "kind", None)
        if kind == LinkEventKind.READY:
            self._honour_identify(runner.link.identify)
        state = runner.loop.supervisor.state.name
        self.notifier.status(f"{state}; link {event}")
        if kind == LinkEventKind.READY and not self.reached_rig:
            self.reached_rig = True
            self.notifier.ready(f"{state}; link {event}")

    def _honour_identify(self, identify) -> None:
        fw = getattr(identify, "servo_angle_max_rad", None)
        limit = self.runner.loop.controller.set_angle_limit(fw)
        if limit == self.angle_limit_rad:
            return
        self.angle_limit_rad = limit
        cfg_max = self.cfg.limits.phi_max
        if fw is not None and limit < cfg_max:
            log.warning("servo angle limit %.4f rad: the firmware's servo_angle_max_rad (IDENTIFY), "
                        "below limits.phi_max %.4f rad", limit, cfg_max)
        else:
            log.info("servo angle limit %.4f rad: limits.phi_max (the firmware allows %s rad)",
                     limit, "?" if fw is None else f"{fw:.4f}")

    def _poll_signals(self) -> bool:
        """Called by the runner before every tick: apply a reload, say whether to stop."""
        if self.reload_requested:
            self.reload_requested = False
            self.reload()
        return self.stop_requested

    def reload(self) -> None:
        """SIGHUP: read the config file again; apply what can change while balancing."""
        where = ConfigLocation(Path(self.cfg.source), self.cfg.origin or "reload")
        try:
            new = load_config(where)
        except ConfigError as exc:
            log.error("config reload refused, the running config stays: %s", exc)
            self.notifier.status(f"config reload refused: {exc}")
            return
        self.cfg = apply_reload(self.runner.loop.controller, self.cfg, new, log)
        self.notifier.status(f"config reloaded from {where.path}")
        if self.control is not None:
            self.control.reloaded(new)   # live tuning = the file again; `save` compares with it

    def run(self, duration_s: float | None) -> int:
        """Probe, then run the loop until stopped or ``duration_s`` (from now) passed."""
        start = self.clock.now()
        deadline = None if duration_s is None else start + duration_s
        self.notifier.status(f"starting: opening {self.url}")
        try:
            port = self.wait_for_port(deadline)
        except PortFault as fault:
            log.error("%s", fault)
            self.notifier.stopping(f"refusing to run: {fault}")
            return EXIT_USAGE
        if port is None:
            self.notifier.stopping("stopped before the rig was reached")
            return self._never_reached(duration_s)
        runner = self.build(port)
        remaining = None if deadline is None else max(0.0, deadline - self.clock.now())
        code = 0
        collector = IdleCollector() if self.cfg.daemon.gc_in_idle else None
        if collector is not None:
            collector.start()                       # everything start-up built is frozen
            runner.idle = collector.collect
        try:
            runner.run(remaining, should_stop=self._poll_signals)
        except ProtocolMismatch as exc:
            log.error("refusing to run: %s", exc)
            code = EXIT_USAGE
        finally:
            if collector is not None:
                collector.stop()
            self.notifier.stopping(f"stopping: {runner.loop.supervisor.state.name}")
            runner.link.level_and_close()  # LEVEL first: never leave the plate tilted
            if self.control is not None:
                self.control.close()
        self._summary()
        if code == 0 and not self.reached_rig and not self.stop_requested:
            return self._never_reached(duration_s)
        return code

    def _never_reached(self, duration_s: float | None) -> int:
        if duration_s is not None and not self.stop_requested:
            log.error("never reached the rig at %s in %.1f s", self.url, duration_s)
            return EXIT_NEVER_REACHED
        return 0

    def _summary(self) -> None:
        runner = self.runner
        stats, sup, c = runner.stats, runner.loop.supervisor, runner.link.counters
        log.info("stopped after %d ticks in state %s (%d on a frame, %d on the timeout, %d "
                 "frames missed, %d coalesced): %d deadline misses, late by %.3f ms on average, "
                 "%.3f ms at most", stats.ticks, sup.state.name, stats.frame_ticks,
                 stats.timeout_ticks, stats.missed_frames, stats.coalesced,
                 stats.deadline_misses, stats.mean_late_s * 1e3, stats.max_late_s * 1e3)
        log.info("link: %d frames received, %d sent, %d CRC errors, %d sequence gaps, "
                 "%d reconnects, %d link losses, %d firmware resets", c.frames_rx, c.frames_tx,
                 c.crc_errors, c.seq_gaps, max(0, c.opens - 1), c.link_losses, c.firmware_resets)
        if self.watchdog is not None:
            log.info("watchdog: %d pings, %d late ticks", self.watchdog.pings,
                     self.watchdog.late_ticks)


def apply_scheduling(priority: int, cpus: str, osmod=os) -> list[str]:
    """``daemon.realtime_priority`` and ``daemon.cpu_affinity``: SCHED_FIFO at ``priority``
    (0: leave the policy as started) and pinning to ``cpus`` (empty: leave it).  Returns a
    one-line problem per setting that could not be applied (the daemon runs on without)."""
    from .config import parse_cpus

    problems = []
    if priority:
        try:
            osmod.sched_setscheduler(0, osmod.SCHED_FIFO, osmod.sched_param(priority))
        except (OSError, AttributeError) as exc:
            problems.append(f"daemon.realtime_priority {priority}: SCHED_FIFO refused "
                            f"({getattr(exc, 'strerror', None) or exc}; needs CAP_SYS_NICE or "
                            f"LimitRTPRIO)")
    wanted = parse_cpus(cpus)
    if wanted:
        try:
            osmod.sched_setaffinity(0, wanted)
        except (OSError, AttributeError) as exc:
            problems.append(f"daemon.cpu_affinity {cpus!r}: refused "
                            f"({getattr(exc, 'strerror', None) or exc})")
    return problems


def realtime_report() -> tuple[str, str]:
    """(scheduling, memory) of this process, one phrase each, for the start-up log."""
    try:
        policy = os.sched_getscheduler(0)
        prio = os.sched_getparam(0).sched_priority
    except OSError as exc:
        sched = f"scheduling unknown ({exc.strerror})"
    else:
        names = {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}
        if policy in names:
            sched = f"real-time scheduling {names[policy]} priority {prio}"
        else:
            sched = "no real-time scheduling (SCHED_OTHER; the unit's CPUSchedulingPolicy=fifo gives it)"
    return sched, _lock_memory()


def _lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE): no page fault stalls the loop."""
    MCL_CURRENT, MCL_FUTURE = 1, 2
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            return "memory locked (mlockall)"
        err = ctypes.get_errno()
    except (OSError, AttributeError) as exc:
        return f"memory not locked ({exc})"
    return f"memory not locked (mlockall: {os.strerror(err)}; the unit's LimitMEMLOCK=infinity allows it)"


def _unlock_memory() -> None:
    try:
        ctypes.CDLL(None).munlockall()
    except (OSError, AttributeError):
        pass


def run_daemon_command(cfg, args) -> int:
    """``balancer run``: control the rig at ``--port`` until stopped."""
    from .errors import UsageError
    from .outputs import check_output

    apply_config_level(cfg.daemon.log_level)
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    check_output("--csv", args.csv)
    url = args.port or cfg.serial.url
    service = Service(cfg, url, _trajectory(cfg, args))
    previous = service.install_signals()
    try:
        return _run_service(service, cfg, url, args)
    finally:
        service.notifier.close()
        _unlock_memory()  # the process goes on (tests, callers): leave it as it was
        for signo, handler in previous.items():
            signal.signal(signo, handler)


def _run_service(service: Service, cfg, url: str, args) -> int:
    from .outputs import write_csv_output

    from . import cpu_latency

    for problem in apply_scheduling(cfg.daemon.realtime_priority, cfg.daemon.cpu_affinity):
        log.warning("%s", problem)
    sched, memory = realtime_report()
    with cpu_latency.held(cfg.daemon.cpu_latency_us) as (qos, problem):
        if problem:
            log.warning("%s", problem)
        log.info("config %s (%s)", cfg.source, cfg.origin or "given")
        log.info("controlling the rig at %s at %g Hz; %s; %s; %s", url, cfg.controller.rate_hz,
                 sched, memory, cpu_latency.describe(qos, problem))
        if sys.stderr.isatty():
            print("balancer: Ctrl-C to stop", file=sys.stderr, flush=True)
        code = service.run(args.duration)
    if args.csv and service.buffer is not None:
        write_csv_output(args.csv, service.buffer.records(), log.error)
    return code


def _trajectory(cfg, args):
    """What ``balancer run`` follows: ``--target``/``--waypoints`` (planned moves from the
    centre), else the ``--scenario``'s reference, resized by its size options."""
    from . import sizing
    from .errors import UsageError
    from .trajectories import build

    target, points = getattr(args, "target", None), getattr(args, "waypoints", None)
    dwell_s, loop = getattr(args, "dwell_s", None), bool(getattr(args, "loop", False))
    sizes = {k: v for k, v in sizing.size_options(args).items() if v is not None}
    if target is not None or points is not None:
        if target is not None and points is not None:
            raise UsageError("give --target or --waypoints, not both")
        if getattr(args, "scenario", "hold") != "hold" or sizes:
            raise UsageError("--target/--waypoints plan their own moves: drop --scenario and "
                             "its size options")
        if target is not None and (dwell_s is not None or loop):
            raise UsageError("--dwell-s and --loop go with --waypoints, not --target")
        pts = [sizing.parse_point_mm(target)] if target is not None else sizing.parse_points_mm(points)
        traj = sizing.waypoint_trajectory(cfg, pts, dwell_s=1.0 if dwell_s is None else dwell_s,
                                          loop=loop)
        log.info("%d planned move(s), %.2f s from t = %g s", len(traj.moves), traj.duration_s,
                 sizing.START_DELAY_S)
        return traj
    if dwell_s is not None or loop:
        raise UsageError("--dwell-s and --loop go with --waypoints")
    sc, notes = sizing.size_scenario(args.scenario, cfg, **sizing.size_options(args))
    for n in notes:
        log.warning("%s", n)   # a move slowed to what the rig can follow
    spec = sc.trajectory  # the scenario's reference, without its world
    return build(spec.kind, spec.args, cfg)
