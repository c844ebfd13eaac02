"""Fingerprint of lock-step runs: one sha256 per scenario and config variant over every
telemetry record (all fields, ``repr`` of each value) and the true ball path.

    python benchmarks/lockstep_fingerprint.py [--quick] [> before.txt]

Lock-step runs are deterministic, so a change meant to be purely mechanical (a speed-up, a
refactor) must leave every line of this output unchanged: run it before and after, and
``diff`` the two.  A line that differs means behaviour changed (even by one rounding).  The
variants cover the config switches the tick path branches on (features off, the older
gains, the Gaussian update, dither, a level offset, swapped sensor axes, the online
dead-time observer).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.simulation import run_lockstep  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"
SCENARIOS = ("step", "hold", "circle", "figure8", "square", "disturbance")
#: The settings of the older default config, and the features added since switched off.
LIKE = {"estimator.plate_rate_model": False, "estimator.measurement_std_m": 0.0,
        "controller.kp": 40.0, "controller.ki": 5.0, "controller.kd": 12.0}
OFF = {"controller.kick_recovery": False, "servo.deadband_rad": 0.0,
       "estimator.bias_time_constant_s": 0.0}
VARIANTS = {
    "default": {},
    "like": LIKE,
    "like+off": {**LIKE, **OFF},
    "gaussian": {"estimator.measurement_model": "gaussian"},
    "dither": {"controller.deadband_dither": "always"},
    "offset": {"servo.zero_offset_rad": [0.01, -0.02], "estimator.bias_time_constant_s": 0.3},
    "axes": {"sensor.axes": "y,-x", "controller.setpoint_weight": 0.6,
             "controller.integral_settled_speed_m_s": 0.01},
    "notau": {"servo.time_constant_s": [0.02, 0.0], "controller.feedforward": False},
    "delay": {"estimator.dead_time_adapt": True},
}


def _fields(rec):
    if dataclasses.is_dataclass(rec):
        return tuple(getattr(rec, f.name) for f in dataclasses.fields(rec))
    return tuple(rec)


def fingerprint(cfg, scenario: str) -> tuple[int, str]:
    """``(records, sha256 prefix)`` of one lock-step run."""
    r = run_lockstep(cfg, scenario)
    h = hashlib.sha256()
    for rec in r.records:
        h.update(repr(_fields(rec)).encode())
    h.update(repr(r.truth).encode())
    return len(r.records), h.hexdigest()[:16]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="only the first three variants")
    args = ap.parse_args()
    cfg0 = load_config(CONFIG)
    names = list(VARIANTS)[:3] if args.quick else list(VARIANTS)
    for name in names:
        cfg = cfg0.replace(**VARIANTS[name]) if VARIANTS[name] else cfg0
        for sc in SCENARIOS:
            n, digest = fingerprint(cfg, sc)
            print(f"{name:<9} {sc:<12} {n:6d} {digest}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
