"""The daemon on rigs that differ from its config (issue: rig bring-up), measured, not asserted.

Lock-step, the shipped config as the daemon's belief; each row's rig has differences the
daemon is not told (the finer grids are declared).  Prints the Markdown table the README
shows, and how long the integral takes to remove a 0.03 rad level offset nobody declared.

    python benchmarks/bench_robustness.py [--config FILE]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from balancer_daemon.config import load_config  # noqa: E402
from balancer_daemon.robustness import (format_table, level_offset_removal_s,  # noqa: E402
                                        robustness_table)

CONFIG = Path(__file__).resolve().parents[1] / "config" / "balancer.yaml"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(CONFIG))
    args = ap.parse_args()
    cfg = load_config(args.config)
    c = cfg.controller
    print(f"robustness, lock-step, daemon config {args.config} (kp {c.kp:g}, ki {c.ki:g}, "
          f"kd {c.kd:g}); 30 mm shaped step and the released-ball hold")
    wall = time.perf_counter()
    print(format_table(robustness_table(cfg)))
    t = level_offset_removal_s(cfg)
    print(f"\nundeclared 0.03 rad level offset: ball within 1 mm of the centre for good after "
          f"{'never (20 s)' if t == float('inf') else f'{t:.1f} s'}")
    print(f"estimator.bias_time_constant_s {cfg.estimator.bias_time_constant_s:g} s (0: no "
          "bias observer); the trade-offs of the gains and of the observer are in README")
    e = cfg.estimator
    print(f"estimator.dead_time_adapt {str(e.dead_time_adapt).lower()} (max "
          f"{e.dead_time_adapt_max_s:g} s); the rows 'observer on' switch it on in the daemon")
    print(f"({time.perf_counter() - wall:.1f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
