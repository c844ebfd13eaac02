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
    print("the shipped gains (kp 25.6, ki 2.56, kd 9.6, estimator.measurement_std_m 0.3 mm) were "
          "chosen robust first (issue 12): on the reference rig they give up, of issue 14's "
          "figures, the kick resettle (0.44/0.65 s vs <= 0.45), the kick peak (14.7 mm vs 11.8) "
          "and circle tracking (0.70 mm vs 0.31): see README")
    print(f"({time.perf_counter() - wall:.1f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
