"""The loop's cost per tick against an older commit, in alternated rounds of one session.

    python benchmarks/loop_ab.py [--old COMMIT] [--rounds N] [--ticks N]

Exports ``COMMIT``'s tree (``git archive``, into a temporary directory) and runs its
``benchmarks/bench_loop.py`` and this tree's in alternation, round after round, so the
machine's load moves every variant alike; prints each variant's median over the rounds of
the ``ControlLoop.step`` Hold and Circle medians, and its ratio to the old commit's.

The variants of this tree:

* ``default``: the shipped config, every feature added since the old commit at work;
* ``old settings``: the config values the old commit shipped (``--old-settings``);
* ``old settings, new features off``: the same with every feature added since switched
  off (``--new-features``): the same work per tick as the old commit did, so the figure a
  restructuring must keep.

The defaults describe 3bc0377, the commit before the estimator, the scenarios and the link
were reshaped; for another commit give its own ``--old-settings`` / ``--new-features``
(``KEY=VALUE`` items as ``bench_loop.py --set`` takes them).  Timings on a shared machine
are noisy: compare the ratios, not the absolute figures, and use several rounds.
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OLD_COMMIT = "3bc0377"
#: The values 3bc0377 shipped where the config has changed since.
OLD_SETTINGS = ("estimator.plate_rate_model=false", "estimator.measurement_std_m=0",
                "controller.kp=40", "controller.ki=5", "controller.kd=12")
#: The features added since 3bc0377, switched off.
NEW_FEATURES_OFF = ("controller.kick_recovery=false", "servo.deadband_rad=0",
                    "estimator.bias_time_constant_s=0", "estimator.noise_window_s=0",
                    "controller.kick_brace_m_s2=0")
_LINE = re.compile(r"ControlLoop\.step, (\w+)\s.*?median\s+([\d.]+) us")


def export(commit: str, into: Path) -> Path:
    """``commit``'s tree written under ``into``; exits with a one-line message if git cannot."""
    try:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        err = getattr(exc, "stderr", b"") or b""
        raise SystemExit(f"loop_ab: cannot export {commit!r} from {ROOT} (a git checkout is "
                         f"needed): {err.decode(errors='replace').strip() or exc}")
    return into


def bench(tree: Path, ticks: int, sets: tuple[str, ...]) -> dict[str, float]:
    """One run of ``tree``'s bench_loop.py: ``{"Hold": median_us, "Circle": median_us}``."""
    cmd = [sys.executable, str(tree / "benchmarks" / "bench_loop.py"), "--ticks", str(ticks)]
    for item in sets:
        cmd += ["--set", item]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"loop_ab: {' '.join(cmd)} failed: {out.stderr.strip()[-300:]}")
    return {m.group(1): float(m.group(2)) for m in _LINE.finditer(out.stdout)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", default=OLD_COMMIT, help="the older commit (default %(default)s)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--old-settings", nargs="*", default=list(OLD_SETTINGS), metavar="K=V")
    ap.add_argument("--new-features", nargs="*", default=list(NEW_FEATURES_OFF), metavar="K=V")
    args = ap.parse_args()
    if args.rounds < 1 or args.ticks < 1000:
        ap.error("--rounds >= 1 and --ticks >= 1000")
    old_settings, off = tuple(args.old_settings), tuple(args.new_features)
    with tempfile.TemporaryDirectory(prefix="loop_ab_") as tmp:
        old = export(args.old, Path(tmp))
        variants = {f"old commit {args.old}": (old, ()),
                    "this tree, default": (ROOT, ()),
                    "this tree, old settings": (ROOT, old_settings),
                    "this tree, old settings, new features off": (ROOT, old_settings + off)}
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in variants}
        for r in range(args.rounds):
            for name, (tree, sets) in variants.items():
                runs[name].append(bench(tree, args.ticks, sets))
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr, flush=True)
    base = None
    print(f"ControlLoop.step median, us per tick (median of {args.rounds} alternated rounds, "
          f"each the best of bench_loop's 3 x {args.ticks} ticks)")
    for name, results in runs.items():
        med = {traj: statistics.median(r[traj] for r in results) for traj in ("Hold", "Circle")}
        base = base or med
        ratio = "  ".join(f"{traj} {med[traj]:6.2f} ({med[traj] / base[traj] - 1.0:+6.1%})"
                          for traj in med)
        print(f"  {name:<44} {ratio}")
    print("old settings: " + " ".join(old_settings))
    print("new features off: " + " ".join(off))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
