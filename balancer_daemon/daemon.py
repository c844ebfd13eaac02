"""Composition root of the service: the real clock, the real serial link, the loop, signals.

``balancer run --port URL`` lands here.  On the rig the URL is the microcontroller's device
(``/dev/ttyACM0``); against the simulated rig it is the pty path ``balancer simrig``
printed.  Nothing below knows which.

Safety on the way out: on SIGTERM/SIGINT (systemd stop, Ctrl-C) the daemon sends LEVEL
before closing the port, and the firmware's own watchdog levels the plate if the daemon
dies without a word.
"""

from __future__ import annotations

import logging
import signal
import sys

from .clock import MonotonicClock
from .link import Link, ProtocolMismatch
from .loop import ControlLoop
from .runner import Runner
from .telemetry import TelemetryBuffer, write_csv

__all__ = ["build_runner", "run_daemon_command"]

log = logging.getLogger("balancer.daemon")


def build_runner(cfg, url: str, trajectory=None, clock=None):
    """The production wiring: MonotonicClock + serial Link(url) + ControlLoop + Runner."""
    clock = clock or MonotonicClock()
    link = Link.from_config(cfg.serial, url, clock=clock)
    loop = ControlLoop(cfg, trajectory, t0=clock.now())
    buffer = TelemetryBuffer(int(cfg.daemon.telemetry_buffer_s * cfg.controller.rate_hz))
    runner = Runner(loop, link, clock, 1.0 / cfg.controller.rate_hz, on_record=buffer.append)
    return runner, buffer


def run_daemon_command(cfg, args) -> int:
    """``balancer run``: control the rig at ``--port`` until stopped."""
    from .errors import UsageError
    from .sim.scenarios import SCENARIOS
    from .trajectories import build

    logging.basicConfig(level=cfg.daemon.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    url = args.port or cfg.serial.url
    spec = SCENARIOS[args.scenario].trajectory  # the scenario's reference, without its world
    trajectory = build(spec.kind, spec.args)
    runner, buffer = build_runner(cfg, url, trajectory)
    stopping = {"flag": False}

    def _stop(signo, _frame):
        stopping["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(f"balancer: controlling the rig at {url} at {cfg.controller.rate_hz:g} Hz "
          "(Ctrl-C to stop)", file=sys.stderr, flush=True)
    try:
        stats = runner.run(args.duration, should_stop=lambda: stopping["flag"])
    except ProtocolMismatch as exc:
        print(f"balancer: refusing to run: {exc}", file=sys.stderr)
        return 2
    finally:
        runner.link.level_and_close()  # LEVEL first: never leave the plate tilted
    sup = runner.loop.supervisor
    print(f"balancer: stopped after {stats.ticks} ticks, {stats.deadline_misses} deadline misses, "
          f"state {sup.state.name}", file=sys.stderr)
    if args.csv:
        write_csv(args.csv, buffer.records())
    return 0
