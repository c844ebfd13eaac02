"""SIGHUP: which config changes apply to a running daemon, and applying them bumplessly.

Gains and limits apply between two ticks without dropping the ball: the controller's
``set_gains`` keeps the integral state (its contribution, in m/s^2, not the error sum, so a
new ``ki`` does not jump), ``set_feedforward`` moves the feedforward's last value into the
integral, ``set_limits`` bounds the very next command.  Everything else (the port, the
rates, the rig's geometry, the estimator) was built into objects at start: those keys are
named in the log as needing a restart, and keep their running values.
"""

from __future__ import annotations

import dataclasses
import logging

from .logs import apply_config_level

__all__ = ["HOT_KEYS", "config_changes", "apply_reload"]

#: Keys a running daemon applies at once.
HOT_KEYS = ("controller.kp", "controller.ki", "controller.kd", "controller.setpoint_weight",
            "controller.feedforward", "limits.phi_max", "limits.phidot_max", "daemon.log_level")


def config_changes(old, new) -> list[tuple[str, object, object]]:
    """``(section.key, old value, new value)`` for every key that differs."""
    out = []
    for section in dataclasses.fields(old):
        a, b = getattr(old, section.name), getattr(new, section.name)
        if not dataclasses.is_dataclass(a):
            continue
        for f in dataclasses.fields(a):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if va != vb:
                out.append((f"{section.name}.{f.name}", va, vb))
    return out


def apply_reload(controller, running, new, log: logging.Logger):
    """Apply ``new``'s hot keys to ``controller``; return the config now in force.

    The returned config is ``running`` with the hot keys replaced (the others keep their
    running values until a restart), so a later reload compares against what runs.
    """
    changes = config_changes(running, new)
    if not changes:
        log.info("config reload: %s unchanged", new.source)
        return running
    hot = {k: v for k, _old, v in changes if k in HOT_KEYS}
    cold = [k for k, _old, _v in changes if k not in HOT_KEYS]
    g = {k.split(".")[1]: hot[k] for k in ("controller.kp", "controller.ki", "controller.kd",
                                           "controller.setpoint_weight") if k in hot}
    if g:
        controller.set_gains(**g)
    if "controller.feedforward" in hot:
        controller.set_feedforward(hot["controller.feedforward"])
    if "limits.phi_max" in hot or "limits.phidot_max" in hot:
        controller.set_limits(hot.get("limits.phi_max"), hot.get("limits.phidot_max"))
    if "daemon.log_level" in hot:
        apply_config_level(hot["daemon.log_level"])
    if hot:
        log.info("config reload: applied %s", ", ".join(
            f"{k} {old!r} -> {v!r}" for k, old, v in changes if k in hot))
    if cold:
        log.warning("config reload: %s changed but need a restart (systemctl restart "
                    "balancer); running with the old values", ", ".join(cold))
    return running.replace(**hot) if hot else running
