"""YAML configuration -> frozen, validated dataclasses.

Every key of every section is declared once, here, with its type, its default (or
``REQUIRED``), its bounds and its unit.  Loading rejects what a user most often gets
wrong, each with one line that names the file and the key path:

* unknown keys (a typo such as ``m_bal``),
* missing required keys,
* wrong types (``"0.1"`` where a number belongs, ``true`` for a mass),
* impossible values (non-positive masses and lengths, ``OS >= L``, limits <= 0),
* malformed YAML.

Units are SI throughout (metres, kilograms, radians, seconds).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any, Mapping

import yaml

from .model import parse_axes

__all__ = [
    "ConfigError",
    "Config",
    "RigConfig",
    "FrictionConfig",
    "LimitsConfig",
    "ServoConfig",
    "SensorConfig",
    "EstimatorConfig",
    "ControllerConfig",
    "SerialConfig",
    "SimConfig",
    "DaemonConfig",
    "load_config",
    "parse_config",
    "override",
    "default_config_path",
    "locate_config",
    "ConfigLocation",
    "packaged_config",
    "DEFAULT_CONFIG_SEARCH",
    "ETC_CONFIG",
]


class ConfigError(Exception):
    """A configuration problem, reported as one line: ``FILE: key.path: what is wrong``."""

    def __init__(self, source: str, key_path: str, problem: str):
        self.source = source
        self.key_path = key_path
        self.problem = problem
        where = f"{source}: {key_path}: " if key_path else f"{source}: "
        super().__init__(where + problem)


def _key(unit: str, doc: str = "", *, default: Any = dataclasses.MISSING, above: float | None = None,
         min: float | None = None, max: float | None = None, below: float | None = None,
         choices: tuple | None = None, nullable: bool = False, pair: str | None = None,
         check: Any = None):
    """Declare a config key: unit, bounds and doc travel with the field (Klipper-style getters).

    ``pair``: the key also takes ``[x, y]`` (one value per axis, each within the bounds);
    ``"number"`` keeps a plain number as given, ``"always"`` stores ``(v, v)`` for a number.
    ``check``: ``value -> problem or None`` for a string whose syntax no choice list covers.
    """
    meta = {"unit": unit, "doc": doc, "above": above, "min": min, "max": max, "below": below,
            "choices": choices, "nullable": nullable, "pair": pair, "check": check}
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def _axes_problem(spec: str) -> str | None:
    try:
        parse_axes(spec)
    except ValueError as exc:
        return str(exc)
    return None


# --------------------------------------------------------------------------- sections

@dataclass(frozen=True)
class RigConfig:
    """Geometry and masses of the rig (names follow the seed's nomenclature)."""

    L: float = _key("m", "plate side length", above=0)
    OS: float = _key("m", "offset of the rack attachment from the far plate edge", min=0)
    r_p: float = _key("m", "pinion (servo gear) pitch radius", above=0)
    r_ball: float = _key("m", "ball radius", above=0)
    m_ball: float = _key("kg", "ball mass", above=0)
    m_platform: float = _key("kg", "plate mass", above=0)
    m_rack: float = _key("kg", "rack mass (one axis)", min=0)
    m_pinion: float = _key("kg", "pinion mass (one axis)", min=0)
    g: float = _key("m/s^2", "gravitational acceleration", default=9.81, above=0)


@dataclass(frozen=True)
class FrictionConfig:
    """Dissipative forces on the rolling ball."""

    b: float = _key("N s/m", "viscous damping coefficient", min=0)
    mu_r: float = _key("1", "rolling-resistance coefficient", min=0, max=0.1)
    rho: float = _key("kg/m^3", "air density", min=0)
    C_d: float = _key("1", "drag coefficient on the frontal area pi r_ball^2", min=0)
    epsilon: float = _key("m/s", "tanh smoothing velocity of the rolling-resistance sign", above=0)


@dataclass(frozen=True)
class LimitsConfig:
    """What the controller may ever command, and the plate's usable half-width."""

    phi_max: float = _key("rad", "largest servo angle commanded", above=0, below=math.pi / 2)
    phidot_max: float = _key("rad/s", "largest servo angle rate commanded", above=0)
    x_max: float = _key("m", "largest ball excursion from the centre the design admits", above=0)


@dataclass(frozen=True)
class ServoConfig:
    """Hobby position servo: the simulator's model of it, and the estimator's (its lag).

    In a plant config (``balancer sim --plant-config``) these keys say how the rig IS; in the
    daemon's config, what the daemon BELIEVES (it models the lag and dead time, adds the
    zero offset to every command).
    """

    time_constant_s: float | tuple = _key("s", "first-order lag of the servo position loop "
                                          "(a number, or [x, y] per axis)", default=0.02, min=0,
                                          max=1.0, pair="number")
    dead_time_s: float = _key("s", "pure delay from a servo command to the servo moving (beyond "
                              "the PWM frame wait)", default=0.0, min=0, max=0.5)
    zero_offset_rad: tuple = _key("rad", "[x, y] servo angles at which the plate is level",
                                  default=(0.0, 0.0), min=-0.2, max=0.2, pair="always")
    backlash_rad: float = _key("rad", "gear play between servo and plate (total width)",
                               default=0.0, min=0, max=0.1)
    slew_max_rad_s: float = _key("rad/s", "servo slew-rate limit", default=5.0, above=0)
    deadband_rad: float = _key("rad", "command change below which the servo does not move",
                               default=0.002, min=0)
    pwm_rate_hz: float = _key("Hz", "PWM update rate; the command is held between updates",
                              default=50.0, above=0)
    angle_max_rad: float = _key("rad", "mechanical angle limit of the servo", default=0.30, above=0,
                                below=math.pi / 2)


@dataclass(frozen=True)
class SensorConfig:
    """The IR beam grid under the plate."""

    pitch_m: float = _key("m", "beam pitch along each axis", default=0.0025, above=0)
    scan_rate_hz: float = _key("Hz", "full-grid scans per second (one BALL frame each)",
                               default=200.0, above=0)
    latency_scans: int = _key("scans", "scans between the shadow and its report", default=1, min=0)
    noise_m: float = _key("m", "extra Gaussian noise added to the reported position (sim)",
                          default=0.0, min=0)
    dropout_prob: float = _key("1", "probability that a scan's frame is lost (sim)", default=0.0,
                               min=0, max=1)
    outlier_prob: float = _key("1", "probability that a scan reports a spurious position (sim)",
                               default=0.0, min=0, max=1)
    axes: str = _key("", "how the reported axes map onto the plate's: 'x,y', '-x,y', 'y,x', ... "
                     "(the daemon undoes it)", default="x,y", check=_axes_problem)


@dataclass(frozen=True)
class EstimatorConfig:
    """Kalman filter tuning."""

    process_accel_std_m_s2: float = _key("m/s^2", "unmodelled acceleration (white, per axis)",
                                         default=0.1, above=0)
    measurement_std_m: float = _key("m", "sensor noise on top of quantisation (pitch^2/12)",
                                    default=0.0, min=0)
    gate_sigma: float = _key("1", "Mahalanobis distance beyond which a reading is an outlier",
                             default=5.0, above=0)
    dead_time_s: float | None = _key("s", "total delay from scan to servo motion predicted "
                                     "across; null: derived (sensor latency + mean PWM wait + "
                                     "servo.dead_time_s), set only to override the sum",
                                     default=None, min=0, max=0.5, nullable=True)
    measurement_model: str = _key("", "'cell': a reading means 'the ball is in this grid cell' "
                                  "(truncated Gaussian); 'gaussian': variance pitch^2/12",
                                  default="cell", choices=("cell", "gaussian"))
    lost_after_missing: int = _key("frames", "consecutive missing (NaN, gaps) frames that mean ball "
                                   "lost (a frame with no ball at all while tracking: at once)",
                                   default=10, min=1)
    lost_after_rejected: int = _key("frames", "consecutive gated-out frames that mean ball lost",
                                    default=8, min=1)
    plate_rate_model: bool = _key("", "model the plate's rotation flinging the ball from its "
                                  "hinge (5/7 u theta'^2, model.plate_rate_accel)", default=True)
    bias_time_constant_s: float = _key("s", "time constant of the slow acceleration-bias "
                                       "observer (a plate off level, more rolling resistance; "
                                       "cancelled by the controller); 0: off", default=0.0,
                                       min=0, max=60)
    bias_limit_m_s2: float = _key("m/s^2", "clamp on the acceleration bias per axis",
                                  default=0.5, min=0)
    noise_window_s: float = _key("s", "time constant of the online estimate of reading noise "
                                 "beyond the grid's quantisation (readings off its lattice, "
                                 "estimator/noise.py), which raises measurement_std_m; 0: off",
                                 default=0.0, min=0, max=60)
    noise_max_std_m: float = _key("m", "ceiling of the measurement std that estimate may raise "
                                  "measurement_std_m to", default=0.001, min=0)
    dead_time_adapt: bool = _key("", "learn the dead time beyond the believed one online "
                                 "(from the filter's innovations) and predict across it",
                                 default=False)
    dead_time_adapt_max_s: float = _key("s", "largest extra dead time the online observer "
                                        "may learn", default=0.1, min=0, max=0.3)


@dataclass(frozen=True)
class ControllerConfig:
    """PID on ball acceleration plus inverse-model feedforward."""

    rate_hz: float = _key("Hz", "control loop rate", default=200.0, above=0)
    kp: float = _key("1/s^2", "proportional gain: m/s^2 of command per m of error", default=40.0, min=0)
    ki: float = _key("1/s^3", "integral gain", default=5.0, min=0)
    kd: float = _key("1/s", "derivative gain on estimated velocity (keep below "
                     "tau_servo 5 g / (7 r_ball): the ball rolls with the plate)", default=12.0, min=0)
    setpoint_weight: float = _key("1", "share of the reference in the proportional term (b)",
                                  default=1.0, min=0, max=1)
    integral_limit_m_s2: float = _key("m/s^2", "clamp on the integral term's contribution",
                                      default=0.3, min=0)
    integral_zone_m: float = _key("m", "the integral only integrates this close to the target",
                                  default=0.005, above=0)
    integral_settled_speed_m_s: float = _key("m/s", "... or, with the reference at rest, while "
                                             "the ball is slower than this (held off target by "
                                             "something the model misses); 0: zone only",
                                             default=0.0, min=0)
    feedforward: bool = _key("", "use the inverse model's friction and trajectory feedforward",
                             default=True)
    backlash_compensation: float = _key("1", "share of servo.backlash_rad taken out of every "
                                        "command reversal (backlash inverse); 0: off (a gap "
                                        "believed larger than it is costs more than none)",
                                        default=0.0, min=0, max=1.5)
    deadband_dither: str = _key("", "alternate the servo command by +-servo.deadband_rad/2 "
                                "every PWM frame, so the servo takes small corrections: "
                                "'always', 'never', or 'auto' (when sensor.pitch_m is finer "
                                "than the dead zone 2 deadband / (alpha kp))", default="auto",
                                choices=("auto", "always", "never"))
    kick_recovery: bool = _key("", "meet a kicked ball by its beam-crossing times and plan its "
                               "return (recovery.py, docs/MOTION.md)", default=True)
    kick_brace_m_s2: float = _key("m/s^2", "brake acceleration on a crossing from rest, until "
                                  "the next crossing says kick or drift (0: none)", default=0.0, min=0)


@dataclass(frozen=True)
class SerialConfig:
    """How the daemon reaches the rig's microcontroller."""

    url: str = _key("", "pyserial URL: /dev/balancer (the udev rule's name), /dev/ttyACM0, a pty "
                    "path, loop://, spy://...", default="/dev/balancer")
    baudrate: int = _key("baud", "UART rate (ignored by USB-CDC)", default=115200, above=0)
    link_lost_after_s: float = _key("s", "silence after which the link counts as lost", default=0.2,
                                    above=0)
    handshake_timeout_s: float = _key("s", "wait for IDENTIFY before HELLO is resent", default=0.5,
                                      above=0)
    reconnect_min_s: float = _key("s", "first reconnect backoff", default=0.05, above=0)
    reconnect_max_s: float = _key("s", "largest reconnect backoff", default=2.0, above=0)


@dataclass(frozen=True)
class SimConfig:
    """The simulated rig."""

    plant_rate_hz: float = _key("Hz", "fixed RK4 rate of the plant (a multiple of the control and "
                                "PWM rates)", default=400.0, above=0)
    seed: int = _key("", "seed of the simulator's random generator", default=0, min=0)
    emulate_wire: bool = _key("", "deliver the simulated rig's bytes at serial.baudrate (10 bits "
                              "a byte) instead of at once", default=True)
    usb_latency_s: float = _key("s", "extra latency of a USB-serial adapter on every delivery "
                                "(its latency timer), both directions", default=0.0, min=0, max=1.0)


def parse_cpus(text: str) -> set[int]:
    """``"1"``, ``"0,2"`` -> the CPU numbers (empty text: none).  Raises ValueError."""
    cpus = {int(part) for part in text.split(",") if part.strip()}
    if any(c < 0 for c in cpus):
        raise ValueError("a CPU number is >= 0")
    return cpus


def _cpus_problem(text: str) -> str | None:
    try:
        parse_cpus(text)
    except ValueError:
        return f"{text!r} is not a comma list of CPU numbers (e.g. \"1\" or \"2,3\")"
    return None


@dataclass(frozen=True)
class DaemonConfig:
    """Service behaviour."""

    log_level: str = _key("", "logging level", default="info",
                          choices=("debug", "info", "warning", "error"))
    telemetry_buffer_s: float = _key("s", "seconds of telemetry kept in memory", default=30.0, above=0)
    control_socket: str = _key("", "Unix socket of the live-tuning API (line-delimited JSON, see "
                               "docs/CONTROL.md); empty: no socket",
                               default="/run/balancer/control.sock")
    control_group: str = _key("", "group given the control socket (mode 0660); empty: the "
                              "daemon's own group", default="")
    spin_before_frame_s: float = _key("s", "under SCHED_FIFO/RR, wait for the next BALL frame "
                                      "without sleeping from this long before it is due (the "
                                      "sensor's period is known): the process is running when "
                                      "it comes instead of being woken from an idle CPU; CPU "
                                      "for latency; 0 (and always under SCHED_OTHER, where "
                                      "spinning makes it worse): block in select",
                                      default=0.0003, min=0, max=0.002)
    spin_after_frame_s: float = _key("s", "... and on until this long after it is due (a frame "
                                     "sent late); the wait ends when the frame comes",
                                     default=0.0015, min=0, max=0.004)
    gc_in_idle: bool = _key("", "freeze what start-up built out of the garbage collector's "
                            "sight and run its collections right after a command went out "
                            "(the same thresholds: memory stays bounded) instead of wherever "
                            "an allocation crosses them", default=True)
    realtime_priority: int = _key("", "SCHED_FIFO priority the daemon sets itself at start "
                                  "(1-99; needs CAP_SYS_NICE or an RLIMIT_RTPRIO); 0: keep the "
                                  "scheduling it was started with (the systemd unit's "
                                  "CPUSchedulingPolicy=fifo)", default=0, min=0, max=99)
    cpu_affinity: str = _key("", "CPUs the daemon pins itself to at start, e.g. \"1\" or "
                             "\"2,3\"; empty: any", default="", check=_cpus_problem)
    cpu_latency_us: int = _key("us", "CPU latency QoS the daemon holds while it runs "
                               "(/dev/cpu_dma_latency): 0 keeps idle CPUs polling instead of "
                               "sleeping, so a frame never waits for a CPU to wake (a busy "
                               "CPU when idle: power for latency); -1: ask nothing",
                               default=-1, min=-1, max=1000000)


@dataclass(frozen=True)
class Config:
    """The whole configuration. ``source`` is where it came from (for messages), ``origin``
    why that file was read."""

    rig: RigConfig
    friction: FrictionConfig
    limits: LimitsConfig
    servo: ServoConfig = field(default_factory=ServoConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    serial: SerialConfig = field(default_factory=SerialConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    source: str = "<defaults>"
    origin: str = ""  # why ``source`` was the file read (see locate_config)

    def replace(self, **sections: Any) -> "Config":
        """Copy with whole sections or dotted overrides: ``cfg.replace(**{"controller.kp": 50})``."""
        out = self
        for dotted, value in sections.items():
            if "." in dotted:
                sec, key = dotted.split(".", 1)
                value = _normalise(getattr(out, sec), key, value, out.source)
                new_sec = dataclasses.replace(getattr(out, sec), **{key: value})
                _check_section(new_sec, sec, out.source)
                out = dataclasses.replace(out, **{sec: new_sec})
            else:
                out = dataclasses.replace(out, **{dotted: value})
        _check_cross(out, out.source)
        return out


def _normalise(section, key: str, value: Any, source: str) -> Any:
    """A per-axis key given to :meth:`Config.replace` as a number or a list: as if loaded."""
    f = {f.name: f for f in dataclasses.fields(section)}.get(key)
    if f is not None and f.metadata.get("pair") and value is not None:
        return _coerce_pair(f.metadata["pair"], value, key, source, f)
    return value


SECTIONS: dict[str, type] = {
    "rig": RigConfig, "friction": FrictionConfig, "limits": LimitsConfig, "servo": ServoConfig,
    "sensor": SensorConfig, "estimator": EstimatorConfig, "controller": ControllerConfig,
    "serial": SerialConfig, "sim": SimConfig, "daemon": DaemonConfig,
}
REQUIRED_SECTIONS = ("rig", "friction", "limits")

# --------------------------------------------------------------------------- finding the file

#: The installed rig's config (``balancer install`` puts the reference one there).
ETC_CONFIG = Path("/etc/balancer/balancer.yaml")
#: The reference rig's config inside the package (``balancer_daemon/data``), read with
#: importlib.resources: a wheel installed anywhere has it.
PACKAGED_CONFIG = ("balancer_daemon", "data/balancer.yaml")


def packaged_config() -> Traversable:
    """The packaged reference config (a path-like resource)."""
    package, name = PACKAGED_CONFIG
    return resources.files(package).joinpath(name)


DEFAULT_CONFIG_SEARCH: tuple[Path | Traversable, ...] = (ETC_CONFIG, packaged_config())


@dataclass(frozen=True)
class ConfigLocation:
    """Which config file a command reads, and why that one.

    ``path`` names the file in messages; ``why`` says which rule chose it: ``--config``,
    ``$BALANCER_CONFIG``, ``/etc/balancer/balancer.yaml``, or the packaged reference.
    """

    path: Path | Traversable
    why: str

    def __str__(self) -> str:
        return f"{self.path} ({self.why})"


def locate_config(path: str | os.PathLike | None = None) -> ConfigLocation:
    """The lookup every command uses: ``path`` (``--config``), else ``$BALANCER_CONFIG``,
    else ``/etc/balancer/balancer.yaml`` if it exists, else the packaged reference config."""
    if path is not None:
        return ConfigLocation(Path(path), "--config")
    env = os.environ.get("BALANCER_CONFIG")
    if env:
        return ConfigLocation(Path(env), "$BALANCER_CONFIG")
    if ETC_CONFIG.is_file():
        return ConfigLocation(ETC_CONFIG, str(ETC_CONFIG))
    return ConfigLocation(packaged_config(),
                          f"the packaged reference rig: no --config, no $BALANCER_CONFIG, "
                          f"no {ETC_CONFIG}")


def default_config_path() -> Path | Traversable:
    """Where a command looks when no ``--config`` is given (see :func:`locate_config`)."""
    return locate_config(None).path


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping.

    Plain YAML loading keeps the later value silently, so a key pasted twice (say a
    gain edited in one place and left in another) would make the file say two things
    and the daemon believe one of them without a word.
    """

    def construct_mapping(self, node, deep=False):
        seen: dict[Any, Any] = {}
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None,
                    f"key {key!r} is given twice (first on line {seen[key].line + 1}); "
                    "YAML would keep only the later one", key_node.start_mark)
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


def load_config(path: str | os.PathLike | ConfigLocation | None = None) -> Config:
    """Find (:func:`locate_config`), read and validate a YAML config file.

    The result's ``source`` names the file and ``origin`` says why it was chosen.

    Raises
    ------
    ConfigError
        One line naming the file, the key path and what is wrong.
    """
    where = path if isinstance(path, ConfigLocation) else locate_config(path)
    p = where.path
    source = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(source, "", "no such file") from None
    except IsADirectoryError:
        raise ConfigError(source, "", "is a directory, not a config file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(source, "", f"cannot read: {exc}") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where_ = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(source, "", f"malformed YAML: {where_}{problem}") from None
    return dataclasses.replace(parse_config(data, source), origin=where.why)


def parse_config(data: Any, source: str = "<dict>") -> Config:
    """Validate an already-parsed mapping (what ``yaml.safe_load`` returns)."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(source, "", f"top level must be a mapping of sections, got {_kind(data)}")
    for name in data:
        if name not in SECTIONS:
            raise ConfigError(source, str(name), _unknown("section", name, SECTIONS))
    sections: dict[str, Any] = {}
    for name, cls in SECTIONS.items():
        raw = data.get(name)
        if raw is None:
            if name in REQUIRED_SECTIONS:
                raise ConfigError(source, name, "missing section")
            raw = {}
        if not isinstance(raw, Mapping):
            raise ConfigError(source, name, f"must be a mapping of keys, got {_kind(raw)}")
        sections[name] = _build_section(cls, name, raw, source)
    cfg = Config(**sections, source=source)
    _check_cross(cfg, source)
    return cfg


def override(cfg: Config, changes: Mapping[str, Any], source: str = "<request>") -> Config:
    """``cfg`` with dotted keys changed (``{"controller.kp": 45}``), each value type-checked
    and bounded exactly as in a file; all or nothing.

    Raises
    ------
    ConfigError
        The first unknown key, wrong type or out-of-bounds value (nothing is changed).
    """
    coerced: dict[str, Any] = {}
    for dotted, value in changes.items():
        sec, _, key = str(dotted).partition(".")
        if sec not in SECTIONS:
            raise ConfigError(source, str(dotted), _unknown("section", sec, SECTIONS))
        fields = {f.name: f for f in dataclasses.fields(SECTIONS[sec])}
        if key not in fields:
            raise ConfigError(source, str(dotted), _unknown("key", key, fields))
        coerced[f"{sec}.{key}"] = _coerce(fields[key], value, f"{sec}.{key}", source)
    if not coerced:
        return cfg
    # validated under the request's name (for the messages), returned under the file's
    out = dataclasses.replace(cfg, source=source).replace(**coerced)
    return dataclasses.replace(out, source=cfg.source)


# --------------------------------------------------------------------------- validation

def _build_section(cls: type, name: str, raw: Mapping, source: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in raw:
        if key not in fields:
            raise ConfigError(source, f"{name}.{key}", _unknown("key", key, fields))
    values = {}
    for key, f in fields.items():
        path = f"{name}.{key}"
        if key not in raw:
            if f.default is dataclasses.MISSING:
                raise ConfigError(source, path, f"missing required key ({_describe(f)})")
            continue
        values[key] = _coerce(f, raw[key], path, source)
    obj = cls(**values)
    _check_section(obj, name, source)
    return obj


def _coerce(f: dataclasses.Field, value: Any, path: str, source: str):
    if value is None and f.metadata.get("nullable"):
        return None
    pair = f.metadata.get("pair")
    if pair:
        return _coerce_pair(pair, value, path, source, f)
    want = f.type if isinstance(f.type, type) else {"float": float, "int": int, "str": str,
                                                     "bool": bool}[f.type.split(" | ")[0]]
    if want is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, path, f"must be true or false, got {_kind(value)}")
        return value
    if want is str:
        if not isinstance(value, str):
            raise ConfigError(source, path, f"must be a string, got {_kind(value)}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, path, f"must be a number ({_describe(f)}), got {_kind(value)}")
    if want is int:
        if isinstance(value, float):
            if not value.is_integer():
                raise ConfigError(source, path, f"must be a whole number, got {value!r}")
            value = int(value)
        return value
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(source, path, f"must be finite, got {value!r}")
    return value


def _coerce_pair(pair: str, value: Any, path: str, source: str, f: dataclasses.Field):
    """A number or ``[x, y]`` of numbers -> float (``pair="number"``) or ``(x, y)``."""
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ConfigError(source, path, f"must be a number or [x, y], got a list of "
                              f"{len(value)}")
        return tuple(_number(v, f"{path}[{i}]", source, f) for i, v in enumerate(value))
    v = _number(value, path, source, f)
    return v if pair == "number" else (v, v)


def _number(value: Any, path: str, source: str, f: dataclasses.Field) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, path, f"must be a number ({_describe(f)}), got {_kind(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(source, path, f"must be finite, got {value!r}")
    return value


def _check_section(obj, name: str, source: str) -> None:
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        m = f.metadata
        path = f"{name}.{f.name}"
        if m.get("choices") and v not in m["choices"]:
            raise ConfigError(source, path, f"must be one of {', '.join(m['choices'])}, got {v!r}")
        if m.get("check") is not None and isinstance(v, str):
            problem = m["check"](v)
            if problem:
                raise ConfigError(source, path, problem)
        if m.get("pair") and isinstance(v, (tuple, list)):
            for i, vi in enumerate(v):
                _check_bounds(vi, m, f"{path}[{i}]", source)
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        _check_bounds(v, m, path, source)


def _check_bounds(v: float, m: Mapping, path: str, source: str) -> None:
    unit = f" {m['unit']}" if m.get("unit") and m["unit"] != "1" else ""
    if m.get("above") is not None and not v > m["above"]:
        raise ConfigError(source, path, f"must be > {m['above']:g}{unit}, got {v!r}")
    if m.get("min") is not None and not v >= m["min"]:
        raise ConfigError(source, path, f"must be >= {m['min']:g}{unit}, got {v!r}")
    if m.get("below") is not None and not v < m["below"]:
        raise ConfigError(source, path, f"must be < {m['below']:g}{unit}, got {v!r}")
    if m.get("max") is not None and not v <= m["max"]:
        raise ConfigError(source, path, f"must be <= {m['max']:g}{unit}, got {v!r}")


def _check_cross(cfg: Config, source: str) -> None:
    """Relations between keys that no single bound expresses."""
    rig, lim = cfg.rig, cfg.limits
    if not rig.OS < rig.L:
        raise ConfigError(source, "rig.OS", f"must be smaller than rig.L ({rig.L:g} m), got {rig.OS!r}: "
                          "the rack would sit off the plate")
    if not rig.r_ball < rig.L / 2:
        raise ConfigError(source, "rig.r_ball", f"must be smaller than half the plate (rig.L/2 = "
                          f"{rig.L / 2:g} m), got {rig.r_ball!r}")
    if not lim.x_max <= rig.L / 2:
        raise ConfigError(source, "limits.x_max", f"must be <= rig.L/2 = {rig.L / 2:g} m (the plate "
                          f"edge), got {lim.x_max!r}")
    if cfg.serial.reconnect_max_s < cfg.serial.reconnect_min_s:
        raise ConfigError(source, "serial.reconnect_max_s", "must be >= serial.reconnect_min_s "
                          f"({cfg.serial.reconnect_min_s:g} s), got {cfg.serial.reconnect_max_s!r}")
    for i, off in enumerate(cfg.servo.zero_offset_rad):
        if not abs(off) < cfg.servo.angle_max_rad:
            raise ConfigError(source, f"servo.zero_offset_rad[{i}]", f"must be within the servo's "
                              f"range (servo.angle_max_rad = {cfg.servo.angle_max_rad:g} rad), "
                              f"got {off!r}")
    if cfg.sensor.pitch_m >= rig.L / 2:
        raise ConfigError(source, "sensor.pitch_m", f"must be well below the plate size, got "
                          f"{cfg.sensor.pitch_m!r}")
    for other in ("controller.rate_hz", "servo.pwm_rate_hz", "sensor.scan_rate_hz"):
        sec, key = other.split(".")
        ratio = cfg.sim.plant_rate_hz / getattr(getattr(cfg, sec), key)
        if not (ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            # otherwise scans, ticks and PWM edges fall mid-step and lag by up to a step
            raise ConfigError(source, "sim.plant_rate_hz", f"must be a whole multiple of {other} "
                              f"({getattr(getattr(cfg, sec), key):g} Hz), got "
                              f"{cfg.sim.plant_rate_hz!r}")


def _describe(f: dataclasses.Field) -> str:
    unit = f.metadata.get("unit")
    doc = f.metadata.get("doc", "")
    return f"{doc}, {unit}" if unit and unit != "1" else doc


def _kind(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return f"{type(value).__name__} ({value!r})"


def _unknown(what: str, name: Any, known) -> str:
    import difflib

    close = difflib.get_close_matches(str(name), [str(k) for k in known], n=1)
    hint = f"; did you mean '{close[0]}'?" if close else f"; known: {', '.join(map(str, known))}"
    return f"unknown {what} (a typo?){hint}"
