"""Live tuning: which settings may change while the daemon runs, how a change is
validated and applied, and how it is saved back into the YAML file.

:class:`Tuning` validates a whole change with the config's own declarations
(:func:`~.config.override`: types, bounds, cross-checks) before it applies anything, then
applies it to the loop bumplessly (the controller moves P/D changes into its integral; a new
setpoint is reached by a minimum-jerk move).  :class:`YamlSaver` writes the tuning back into
the file with a round-trip YAML parser, comments and layout kept, atomically, and refuses when
the file changed on disk since it was loaded.  The control socket (:mod:`.control`) is their
user; nothing here does socket I/O.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import stat
from dataclasses import fields as dc_fields
from pathlib import Path
from typing import Any, Callable, Mapping

from . import trajectories as tr
from .config import Config, ConfigError, override

__all__ = ["Tuning", "YamlSaver", "RequestError", "TUNABLES", "LIVE_KEYS", "SETPOINT_MOVE_S",
           "setpoint", "describe_trajectory"]

log = logging.getLogger("balancer.tuning")

#: A setpoint change is a minimum-jerk move of this long (the reference never jumps), s.
SETPOINT_MOVE_S = 0.5

#: Live-tunable config keys, by short name.
TUNABLES: dict[str, str] = {
    "kp": "controller.kp",
    "ki": "controller.ki",
    "kd": "controller.kd",
    "setpoint_weight": "controller.setpoint_weight",
    "integral_limit_m_s2": "controller.integral_limit_m_s2",
    "integral_zone_m": "controller.integral_zone_m",
    "feedforward": "controller.feedforward",
    "phi_max": "limits.phi_max",
    "phidot_max": "limits.phidot_max",
}
#: Keys of ``get``/``set``: the tunables plus the reference.
LIVE_KEYS = tuple(TUNABLES) + ("setpoint", "trajectory")


class RequestError(Exception):
    """A request that is refused; ``str(exc)`` is the reply's ``error``."""


# --------------------------------------------------------------------------- tuning

def _short(key: str) -> str:
    """``controller.kp`` -> ``kp``; short names and the reference keys stay."""
    for short, dotted in TUNABLES.items():
        if key == dotted:
            return short
    return key


def _build_trajectory(spec: Any):
    """A trajectory from ``{"kind": "Step", "args": {...}}``; RequestError if it is not one."""
    if not isinstance(spec, Mapping):
        raise RequestError("trajectory must be an object {\"kind\": ..., \"args\": {...}}")
    unknown = set(spec) - {"kind", "args", "start_in_s"}
    if unknown:
        raise RequestError(f"trajectory: unknown field {sorted(unknown)[0]!r} "
                           "(known: kind, args, start_in_s)")
    kind = spec.get("kind")
    if not isinstance(kind, str) or kind not in tr.kinds():
        raise RequestError(f"trajectory.kind must be one of {', '.join(tr.kinds())}, got {kind!r}")
    args = spec.get("args", {})
    if not isinstance(args, Mapping):
        raise RequestError("trajectory.args must be an object of keyword arguments")
    for k, v in args.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise RequestError(f"trajectory.args.{k} must be a number, got {v!r}")
    try:
        return tr.build(kind, args)
    except (TypeError, ValueError) as exc:
        raise RequestError(f"trajectory {kind}: {exc}") from None


def _start_in(spec: Mapping) -> float:
    v = spec.get("start_in_s", 0.0)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 60.0:
        raise RequestError(f"trajectory.start_in_s must be a number of seconds in [0, 60], got {v!r}")
    return float(v)


def _check_inside(traj, x_max: float, what: str) -> None:
    """RequestError if ``traj`` leaves the square ``|x|, |y| <= x_max`` (limits.x_max)."""
    horizon = float(getattr(traj, "period_s", 0.0) or 0.0)
    horizon = max(horizon, getattr(traj, "t_step_s", 0.0) + getattr(traj, "shape_s", 0.0) + 1.0)
    for k in range(201):
        x, y = traj.sample(horizon * k / 200.0)[:2]
        if not (abs(x) <= x_max and abs(y) <= x_max):
            raise RequestError(f"{what} reaches ({x * 1e3:.1f}, {y * 1e3:.1f}) mm, beyond "
                               f"limits.x_max = {x_max * 1e3:g} mm")


def setpoint(loop, now: float) -> list[float]:
    """Where the reference rests: a Hold's point, a Step's end (a setpoint move on its
    way), else where a moving trajectory is now, m."""
    traj = loop.trajectory
    if isinstance(traj, tr.Step):
        return [traj.x1, traj.y1]
    if isinstance(traj, tr.Hold):
        return [traj.x, traj.y]
    return list(loop._sample(now - loop.t0)[:2])


def describe_trajectory(traj) -> dict:
    kind = type(traj).__name__
    names = [n for n in getattr(type(traj), "__slots__", ()) if not n.startswith("_")]
    args = {n: getattr(traj, n) for n in names if isinstance(getattr(traj, n, None), (int, float))}
    return {"kind": kind, "args": args}


class Tuning:
    """The daemon's live tuning: a validated :class:`~.config.Config` and how to apply it.

    Parameters
    ----------
    cfg : Config
        What the daemon started with.

    Attributes
    ----------
    cfg : Config
        The tuning in force (the loaded config with the live changes).
    """

    def __init__(self, cfg: Config):
        self.cfg = cfg

    def values(self) -> dict[str, Any]:
        """Every tunable's current value, by short name."""
        out = {}
        for short, dotted in TUNABLES.items():
            sec, key = dotted.split(".")
            out[short] = getattr(getattr(self.cfg, sec), key)
        return out

    def dotted_values(self) -> dict[str, Any]:
        """The tunables by dotted config key (what ``save`` writes)."""
        vals = self.values()
        return {TUNABLES[k]: v for k, v in vals.items()}

    def prepare(self, changes: Any, loop, now: float) -> Callable[[], dict]:
        """Validate ``changes`` whole; return the function that applies them (bumplessly).

        Raises
        ------
        RequestError
            Naming the first problem; nothing has been changed.
        """
        if not isinstance(changes, Mapping) or not changes:
            raise RequestError("set needs \"values\": a non-empty object of key: value")
        dotted: dict[str, Any] = {}
        setpoint = trajectory = None
        for key, value in changes.items():
            short = _short(str(key))
            if short in TUNABLES:
                dotted[TUNABLES[short]] = value
            elif short == "setpoint":
                setpoint = value
            elif short == "trajectory":
                trajectory = value
            else:
                import difflib

                close = difflib.get_close_matches(str(key), LIVE_KEYS, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(LIVE_KEYS)}"
                raise RequestError(f"unknown key {key!r}{hint}")
        if setpoint is not None and trajectory is not None:
            raise RequestError("set either setpoint or trajectory, not both")
        try:
            new_cfg = override(self.cfg, dotted, source="request")
        except ConfigError as exc:
            raise RequestError(f"{exc.key_path}: {exc.problem}") from None
        x_max = new_cfg.limits.x_max
        new_traj, t0 = None, now
        if setpoint is not None:
            if (not isinstance(setpoint, (list, tuple)) or len(setpoint) != 2 or
                    any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                        for v in setpoint)):
                raise RequestError(f"setpoint must be [x, y] in metres, got {setpoint!r}")
            x1, y1 = float(setpoint[0]), float(setpoint[1])
            if not (abs(x1) <= x_max and abs(y1) <= x_max):
                raise RequestError(f"setpoint ({x1 * 1e3:.1f}, {y1 * 1e3:.1f}) mm is beyond "
                                   f"limits.x_max = {x_max * 1e3:g} mm")
            x0, y0 = loop._sample(now - loop.t0)[:2]
            # from where the reference is now, without a jump
            new_traj = tr.Step(0.0, x0, y0, x1, y1, shape_s=SETPOINT_MOVE_S)
        elif trajectory is not None:
            new_traj = _build_trajectory(trajectory)
            t0 = now + _start_in(trajectory)
            _check_inside(new_traj, x_max, "trajectory")

        def apply() -> dict:
            self._apply(loop, new_cfg)
            out = {"t0": t0} if new_traj is not None else {}
            if new_traj is not None:
                loop.set_trajectory(new_traj, t0)
            return out

        return apply

    def _apply(self, loop, new: Config) -> None:
        old, self.cfg = self.cfg, new
        c, o = new.controller, old.controller
        ctl = loop.controller
        if (c.kp, c.ki, c.kd, c.setpoint_weight) != (o.kp, o.ki, o.kd, o.setpoint_weight):
            loop.set_gains(c.kp, c.ki, c.kd, c.setpoint_weight)
        for pid in (ctl.pid_x, ctl.pid_y):
            pid.integral_limit = float(c.integral_limit_m_s2)
            pid.integral_zone = float(c.integral_zone_m)
        if c.feedforward != o.feedforward:
            ctl.set_feedforward(c.feedforward)
        set_limits = getattr(ctl, "set_limits", None)
        if set_limits is not None:        # keeps a firmware's tighter angle limit in force
            set_limits(new.limits.phi_max, new.limits.phidot_max)
        else:
            ctl.phi_max = float(new.limits.phi_max)
            ctl.phidot_max = float(new.limits.phidot_max)


# --------------------------------------------------------------------------- save

class YamlSaver:
    """Writes tuning back into the YAML file, comments and all, atomically.

    The file's bytes are fingerprinted when the saver is made (the daemon makes it as it
    loads the config); :meth:`save` refuses if they changed since, so an edit made by hand
    meanwhile is never overwritten.  The new text is checked by the config loader before it
    replaces the old (write a temporary file beside it, fsync, rename, fsync the directory).

    Parameters
    ----------
    path : path of the YAML file the daemon loaded
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.fingerprint = self._fingerprint()

    def _fingerprint(self) -> str:
        import hashlib

        return hashlib.sha256(self.path.read_bytes()).hexdigest()

    def save(self, values: Mapping[str, Any]) -> dict:
        """Write ``{"controller.kp": 45.0, ...}`` into the file.

        Returns ``{"path", "changed": [dotted keys written]}``.

        Raises
        ------
        RequestError
            The file changed on disk since it was loaded, is unreadable, or the result
            would not load.
        """
        from io import StringIO

        from ruamel.yaml import YAML
        from ruamel.yaml.comments import CommentedMap

        from .config import SECTIONS

        try:
            text = self.path.read_text(encoding="utf-8")
            current = self._fingerprint()
        except OSError as exc:
            raise RequestError(f"cannot read {self.path}: {exc.strerror or exc}") from None
        if current != self.fingerprint:
            raise RequestError(f"{self.path} changed on disk since the daemon loaded it: not "
                               "overwriting it (reload the daemon, or copy the values from "
                               "`balancer tune get` by hand)")
        yaml = YAML()                 # round-trip: comments, order and quoting survive
        yaml.width = 4096
        yaml.preserve_quotes = True
        yaml.indent(mapping=2, sequence=4, offset=2)
        doc = yaml.load(text)
        changed = []
        for dotted, value in values.items():
            sec, key = dotted.split(".")
            section = doc.get(sec)
            if section is None:
                section = doc[sec] = CommentedMap()
            default = next((f.default for f in dc_fields(SECTIONS[sec]) if f.name == key), None)
            if key in section:
                old = section[key]
                if old == value and isinstance(old, bool) == isinstance(value, bool):
                    continue
            elif value == default:
                continue
            section[key] = value
            changed.append(dotted)
        if not changed:
            return {"path": str(self.path), "changed": []}
        buf = StringIO()
        yaml.dump(doc, buf)
        new_text = buf.getvalue()
        self._replace(new_text)
        return {"path": str(self.path), "changed": changed}

    def _replace(self, text: str) -> None:
        from .config import load_config

        d = self.path.parent
        tmp = d / f".{self.path.name}.{os.getpid()}.tmp"
        try:
            st = self.path.stat()
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, stat.S_IMODE(st.st_mode))
            try:
                os.write(fd, text.encode("utf-8"))
                try:
                    os.fchown(fd, st.st_uid, st.st_gid)
                except PermissionError:
                    pass
                os.fsync(fd)
            finally:
                os.close(fd)
            try:
                load_config(tmp)
            except ConfigError as exc:
                raise RequestError(f"the saved file would not load ({exc.problem}): not saved") from None
            os.replace(tmp, self.path)
            dfd = os.open(d, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError as exc:
            hint = ""
            if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
                # the temporary file goes beside the config: its directory must be writable
                hint = (f" (the daemon must be able to create files in {d}: under the systemd "
                        f"unit add ReadWritePaths={d} and give the directory to its group)")
            raise RequestError(f"cannot write {self.path}: {exc.strerror or exc}{hint}") from None
        finally:
            try:
                tmp.unlink()
            except OSError:
                pass
        self.fingerprint = self._fingerprint()
