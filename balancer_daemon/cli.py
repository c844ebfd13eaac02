"""The ``balancer`` command: a composition root (the only place, with daemon.py, that
chooses real or simulated back ends).

Every subcommand loads the config the same way and turns bad input into one clear line
on stderr and exit status 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Callable, Sequence

from .config import DEFAULT_CONFIG_SEARCH, ConfigError, load_config
from .errors import UsageError
from .logs import LOG_LEVELS, level_from_args, setup_logging, under_systemd
from .sim.scenarios import scenario_names

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


def _config_help() -> str:
    where = " then the packaged reference config ".join(str(p) for p in DEFAULT_CONFIG_SEARCH)
    return ("YAML config file (default: $BALANCER_CONFIG, else the first that exists of "
            f"{where})")


def _add_global(p: argparse.ArgumentParser, top: bool) -> None:
    """The options every command takes, before or after its name (``balancer --config X
    model`` = ``balancer model --config X``).  On the subcommands they default to
    SUPPRESS, so an option given before the name is not reset by the subparser."""
    d = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument("--config", metavar="FILE", help=_config_help(), **({"default": None} if top else d))
    p.add_argument("-v", "--verbose", action="count", help="log more (debug); overrides "
                   "daemon.log_level", **({"default": 0} if top else d))
    p.add_argument("-q", "--quiet", action="count", help="log less (warnings and errors "
                   "only; -qq: errors only)", **({"default": 0} if top else d))
    p.add_argument("--log-level", choices=LOG_LEVELS, help="log level, overriding "
                   "daemon.log_level, -v and -q", **({"default": None} if top else d))


def _add_config(p: argparse.ArgumentParser) -> None:
    _add_global(p, top=False)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("balancer")
    except PackageNotFoundError:  # a source tree nobody installed
        return "unknown (not installed)"


def _add_firmware(p: argparse.ArgumentParser) -> None:
    from .sim.native_firmware import FIRMWARE_KINDS

    p.add_argument("--firmware", choices=FIRMWARE_KINDS, default="python",
                   help="the simulated rig's firmware: python (the emulator, default) or native "
                        "(the C firmware core of firmware_protocol/c, built with gcc on first use) or "
                        "avr (the ATmega328P image itself under simavr)")


def _add_faults(p: argparse.ArgumentParser) -> None:
    p.add_argument("--faults", metavar="SPEC", default=None,
                   help="faults of the simulated cable and rig, e.g. corrupt=0.01,drop=0.05,"
                        "garbage=0.002,disconnect=2.0+0.5,reboot=4.0,lift=6.0+1.0,stall=x@3.0+0.3,"
                        "latency=0.03@5.0+1.0 (times in s; see balancer_daemon/sim/faults.py)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="balancer",
        description="Real-time servo controller for a 2-D ball-balancer rig, and its simulated rig.",
        epilog="Config lookup: " + _config_help() + ".",
    )
    parser.add_argument("--version", action="version", version=f"balancer {_version()}")
    _add_global(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("model", help="print the rig model report (coefficients, scale table, errors)",
                       description="Print the physics model of the configured rig.")
    _add_config(p)
    p.add_argument("--json", action="store_true", help="print one JSON object (SI floats)")
    p.add_argument("--move-mm", type=float, default=30.0, metavar="MM",
                   help="length of the rest-to-rest move whose least time is shown (default 30)")
    p.set_defaults(func=cmd_model)

    p = sub.add_parser("design", help="propose PID gains from a settling time and overshoot",
                       description="Propose PID gains (physical units) on the linearised rig with "
                                   "servo lag and dead time, using python-control.")
    _add_config(p)
    p.add_argument("--settling-time", type=float, default=0.5, metavar="S",
                   help="wanted 2%% settling time in seconds (default 0.5)")
    p.add_argument("--overshoot", type=float, default=2.0, metavar="PCT",
                   help="wanted overshoot in %% (default 2)")
    p.add_argument("--dead-time-range", metavar="LO,HI",
                   help="check the proposal on the lock-step simulation with this much unmodelled "
                        "servo dead time (s), e.g. 0,0.06; also reports the simulated delay margin")
    p.add_argument("--lag-range", metavar="LO,HI",
                   help="... and this range of true over believed servo lag, e.g. 1,2")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("sim", help="run the daemon loop against the simulated rig",
                       description="Run the very same control loop against the simulated rig, "
                                   "in lock-step virtual time or in real time over a pty.")
    _add_config(p)
    p.add_argument("--scenario", choices=scenario_names(), default="step", help="what to run (default step)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds (default depends on the scenario)")
    p.add_argument("--seed", type=int, default=None, metavar="N", help="random seed (default sim.seed)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: virtual time, as fast as the CPU allows; realtime: over a pty")
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON ('-' for stdout)")
    p.add_argument("--csv", metavar="FILE", help="write the per-tick telemetry as CSV")
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of the run")
    p.add_argument("--plant-config", metavar="FILE",
                   help="simulate the rig described by FILE (how the rig IS) while the daemon "
                        "runs with --config (what it BELIEVES); default: the same file")
    _add_sizes(p)
    _add_firmware(p)
    _add_faults(p)
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("identify", help="measure the rig: axes, zero offsets, dead time, lag, ...",
                       description="Run a short, safe experiment on the rig (ball on the plate, "
                                   "near the centre; the daemon stopped) and estimate the sensor "
                                   "axes, servo zero offsets, dead time, servo lag, backlash, "
                                   "rolling resistance and sensor noise, each with an uncertainty.")
    _add_config(p)
    p.add_argument("--port", metavar="URL", help="pyserial URL or device path (default serial.url)")
    p.add_argument("--plant-config", metavar="FILE",
                   help="no rig: run against the simulated rig of FILE in virtual time")
    p.add_argument("--write", metavar="FILE",
                   help="write a copy of the config with the identified values (comments kept)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of the fit")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("simrig", help="start the simulated rig on a pseudo-terminal",
                       description="Start the simulated rig on a pty and print its path; "
                                   "`balancer run --port PATH` then drives it as real hardware.")
    _add_config(p)
    p.add_argument("--link", metavar="PATH", help="also make PATH a symlink to the pty")
    p.add_argument("--seed", type=int, default=None, metavar="N")
    p.add_argument("--scenario", choices=scenario_names(), default="hold",
                   help="initial ball state and disturbances (default hold)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until stopped)")
    p.add_argument("--truth", metavar="FILE", help="write the true ball trajectory as CSV on exit")
    p.add_argument("--epoch", type=float, default=None, help=argparse.SUPPRESS)  # CLOCK_MONOTONIC t=0
    p.add_argument("--stats", metavar="FILE", help="write what the rig saw (latency, faults) as JSON on exit")
    _add_faults(p)
    _add_firmware(p)
    p.set_defaults(func=cmd_simrig)

    p = sub.add_parser("run", help="run the controller against a rig (real or simulated)",
                       description="Run the control loop from the real clock and a serial link.")
    _add_config(p)
    p.add_argument("--port", metavar="URL", help="pyserial URL or device path (default serial.url)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until stopped)")
    p.add_argument("--scenario", choices=scenario_names(), default="hold",
                   help="reference trajectory to follow (default hold = centre)")
    p.add_argument("--csv", metavar="FILE", help="write the per-tick telemetry as CSV on exit")
    _add_sizes(p)
    p.add_argument("--target", metavar="X_MM,Y_MM",
                   help="move the ball to this point (mm from the plate centre) by a planned "
                        "time-optimal move, starting 2 s into the run (the ball is caught at the "
                        "centre first)")
    p.add_argument("--waypoints", metavar="'X,Y X,Y ...'",
                   help="planned moves through these points (mm), in order")
    p.add_argument("--dwell-s", type=float, default=None, metavar="S",
                   help="rest at each waypoint (default 1 s; with --waypoints)")
    p.add_argument("--loop", action="store_true",
                   help="go round the waypoints forever (with --waypoints)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="the `make demo` job: step and circle over a pty, with plots",
                       description="Run the daemon against the simulated rig over a pty in real "
                                   "time (step, then circle), print the metrics, write plots.")
    _add_config(p)
    p.add_argument("--out", default="out", metavar="DIR", help="where plots go (default ./out)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds per scenario (default: 4 for step, 5 for circle)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("install", help="install the systemd unit, udev rule, user and config",
                       description="Write what the rig needs to run the daemon under systemd: "
                                   "the unit (starting this balancer), a udev rule for "
                                   "/dev/balancer, a sysusers.d and a tmpfiles.d file, and "
                                   "/etc/balancer/balancer.yaml if there is none.")
    _add_config(p)
    p.add_argument("--root", metavar="DIR", help="stage everything under DIR (packagers, tests)")
    p.add_argument("--user", default="balancer", metavar="NAME",
                   help="the daemon's system user (default balancer)")
    p.add_argument("--dry-run", action="store_true", help="write nothing; say what would be written")
    p.set_defaults(func=cmd_install)

    from .tune import add_parsers  # tune, level, plot: the control socket's client side

    add_parsers(sub, _add_config, _delegate)
    return parser


def _add_sizes(p: argparse.ArgumentParser) -> None:
    """The scenario size options (balancer_daemon.sizing checks them against the rig)."""
    g = p.add_argument_group("scenario size (checked against the plate and the rig's limits)")
    g.add_argument("--amplitude-mm", type=float, metavar="MM",
                   help="step: a planned step of this length, from -MM/2 to +MM/2 along x")
    g.add_argument("--radius-mm", type=float, metavar="MM", help="circle: radius")
    g.add_argument("--side-mm", type=float, metavar="MM", help="square: side")
    g.add_argument("--size-mm", type=float, metavar="MM", help="figure8: half-width")
    g.add_argument("--period-s", type=float, metavar="S", help="circle, square, figure8: period")


# --------------------------------------------------------------------------- commands

def _load(args) -> "object":
    return load_config(args.config)


def cmd_install(args) -> int:
    from .install import run_install_command

    return run_install_command(args)


def cmd_model(args) -> int:
    cfg = _load(args)
    from .report import format_model_report, model_report

    if not (args.move_mm > 0 and args.move_mm < 1e6):
        raise UsageError(f"--move-mm must be a length > 0 mm, got {args.move_mm}")
    report = model_report(cfg, move_m=args.move_mm * 1e-3)
    if args.json:
        print(json.dumps(report, indent=2, sort_keys=True))
    else:
        print(format_model_report(report))
    return EXIT_OK


def cmd_design(args) -> int:
    cfg = _load(args)
    from .design import format_design, propose_gains

    if not args.settling_time > 0:
        raise UsageError(f"--settling-time must be > 0 s, got {args.settling_time}")
    if not 0 <= args.overshoot < 100:
        raise UsageError(f"--overshoot must be in [0, 100) %, got {args.overshoot}")
    dead = lag = None
    if args.dead_time_range or args.lag_range:
        from .robustness import parse_range
        try:
            dead = parse_range(args.dead_time_range, "--dead-time-range") if args.dead_time_range else None
            lag = parse_range(args.lag_range, "--lag-range") if args.lag_range else None
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    # the model's margins at the worst servo lag of the range (the largest)
    design = propose_gains(cfg, args.settling_time, args.overshoot,
                           lag_ratio=lag[1] if lag is not None else 1.0)
    check_text, check = "", None
    if dead is not None or lag is not None:
        from .robustness import design_check
        check_text, check = design_check(cfg, design.kp, design.ki, design.kd,
                                         design.delay_margin_s, dead, lag)
    if args.json:
        out = design.to_dict() if hasattr(design, "to_dict") else vars(design)
        if check is not None:
            out["range_check"] = check
        print(json.dumps(out, default=_jsonable, indent=2))
    else:
        print(format_design(design))
        if check_text:
            print(check_text)
    return EXIT_OK


def _jsonable(obj):
    try:
        return obj.tolist()
    except AttributeError:
        return str(obj)


def _check_outputs(args) -> None:
    """Every output path, before any work (a bad one is a usage error, not a lost run)."""
    from .outputs import check_link, check_out_dir, check_output, check_stdout_once

    get = lambda name: getattr(args, name, None)  # noqa: E731
    streams = {"--json": get("json") if isinstance(get("json"), str) else None,
               "--csv": get("csv")}
    check_stdout_once(streams)
    for option, value in streams.items():
        check_output(option, value)
    check_output("--plot", get("plot"), stdout_ok=False, image=True)
    check_output("--truth", get("truth"), stdout_ok=False)
    check_link("--link", get("link"))
    if get("out") is not None:
        check_out_dir("--out", get("out"))


def _delegate(module: str, function: str) -> Callable[[argparse.Namespace], int]:
    """A command that loads the config, then imports its implementation (startup stays quick
    and a bad config is reported before anything heavy is imported)."""

    def command(args) -> int:
        cfg = _load(args)
        _check_outputs(args)
        impl = getattr(importlib.import_module(module, __package__), function)
        return impl(cfg, args)

    command.__name__ = f"cmd_{function}"
    return command


cmd_sim = _delegate(".simulation", "run_scenario_command")
cmd_identify = _delegate(".identify", "run_identify_command")
cmd_simrig = _delegate(".sim.pty_rig", "run_simrig_command")
cmd_run = _delegate(".daemon", "run_daemon_command")
cmd_demo = _delegate(".simulation", "run_demo_command")


# --------------------------------------------------------------------------- entry point

def _say_error(text: str) -> None:
    """One line on stderr; under systemd with the journal's error priority (<3>)."""
    prefix = "<3>" if under_systemd() else ""
    print(f"{prefix}balancer: {text}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    setup_logging(level_from_args(args.verbose, args.quiet, args.log_level))
    try:
        return func(args)
    except ConfigError as exc:
        _say_error(f"config error: {exc}")
        return EXIT_USAGE
    except UsageError as exc:
        _say_error(str(exc))
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("balancer: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
