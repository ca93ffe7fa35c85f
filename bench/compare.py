"""Before and after: `sitl demo`'s speed at two commits, interleaved on this machine.

    python bench/compare.py BASE [HEAD] [--runs N] [--cpu auto|none] [--fast] [--busy-wait]
                            [--scenario S] [--log]

Each commit is checked out into a temporary directory (``git archive``: the working tree is not
touched); then, ``--runs`` times, the seed's `sitl demo` flight (``sitl.demo.run_demo``,
the path of ``lockstep_speed_factor``) is flown once from each, alternating, so a machine that
slows down or speeds up during the comparison affects both alike. ``HEAD`` defaults to the
working tree itself (uncommitted changes included). Prints each run's speed factor (simulated
s per wall s) and the medians; exits 1 when a flight fails. ``--fast`` flies `sitl demo --fast`
(both commits must have it), ``--busy-wait`` `sitl demo --busy-wait` (likewise; ``--cpu`` then
as with it: auto, A,B or none), ``--scenario`` another scenario than the seed, ``--log`` with
the telemetry log the ``sitl demo`` command writes (the path of
``lockstep_logged_speed_factor``). The current environment's Python and packages run both;
the commits' own code comes first on ``PYTHONPATH``. With ``--fast`` one flight from each
commit comes first, not counted: it compiles the kernels into the commit's own cache, as on a
machine that has flown once (a cold first flight compiles them, seconds on a slow host, and
before the fix of 2026-12-21 an autopilot compiled some while its plant waited at t = 0, which
could end the flight).
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FLIGHT_TIMEOUT_S = 300.0
FLY = """
import sys
import tempfile
from pathlib import Path
from sitl.demo import run_demo
from sitl.supervisor import pick_cpu

extra = {"fast": True} if sys.argv[3] == "fast" else {}
cpu = pick_cpu(sys.argv[1])
if sys.argv[4] == "busy":
    from sitl.supervisor import busy_cpus
    extra["busy_wait"] = True
    cpu = busy_cpus(sys.argv[1])
# the processes' lines to stderr: shown when the flight fails
with tempfile.TemporaryDirectory() as tmp:
    if sys.argv[5] == "log":
        extra["log_path"] = Path(tmp) / "flight.tlog"
    metrics, _ = run_demo(sys.argv[2], echo=sys.stderr, cpu=cpu, **extra)
print(metrics["speed_factor"])
"""


def export(rev: str, into: Path) -> Path:
    """The tree of commit ``rev`` under ``into`` (``git archive``)."""
    data = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", rev],
                          check=True, capture_output=True).stdout
    into.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    return into


def fly(tree: Path, cpu: str, scenario: str = "seed", fast: bool = False,
        busy_wait: bool = False, log: bool = False) -> float:
    """One `sitl demo` flight from ``tree``; its speed factor."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    with tempfile.TemporaryDirectory(prefix="bench-compare-") as cwd:
        out = subprocess.run([sys.executable, "-c", FLY, cpu, scenario,
                              "fast" if fast else "reference", "busy" if busy_wait else "sleep",
                              "log" if log else "no-log"],
                             capture_output=True, text=True,
                             cwd=cwd, env=env, timeout=FLIGHT_TIMEOUT_S)
    if out.returncode != 0:
        raise RuntimeError(f"the flight from {tree} failed: {out.stderr.strip()[-3000:]}")
    return float(out.stdout.strip().splitlines()[-1])


def warm_up(tree: Path, args) -> None:
    """One flight from ``tree``, not counted: its kernels compiled into its numba cache (a
    failure is told and passed over: the compiled code is cached all the same)."""
    try:
        fly(tree, args.cpu, args.scenario, args.fast, args.busy_wait, args.log)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"compare: the warm-up flight from {tree} failed (not counted): "
              f"{str(exc)[-300:]}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench/compare.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("base", help="the commit before (any git revision)")
    p.add_argument("head", nargs="?", default=None,
                   help="the commit after (default: the working tree)")
    p.add_argument("--runs", type=int, default=5, help="flights from each (default 5)")
    p.add_argument("--cpu", default="auto", help="as `sitl demo --cpu` (default auto)")
    p.add_argument("--fast", action="store_true", help="fly `sitl demo --fast`")
    p.add_argument("--busy-wait", action="store_true", help="fly `sitl demo --busy-wait`")
    p.add_argument("--scenario", default="seed", help="the scenario (default seed)")
    p.add_argument("--log", action="store_true",
                   help="with the telemetry log, as the `sitl demo` command flies")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-compare-trees-") as tmp:
        trees = {args.base: export(args.base, Path(tmp) / "base")}
        head = args.head or "working tree"
        trees[head] = ROOT if args.head is None else export(args.head, Path(tmp) / "head")
        speeds: dict[str, list[float]] = {name: [] for name in trees}
        try:
            if args.fast:
                for tree in trees.values():
                    warm_up(tree, args)
            for i in range(args.runs):
                for name, tree in trees.items():
                    speeds[name].append(fly(tree, args.cpu, args.scenario, args.fast,
                                            args.busy_wait, args.log))
                print(f"run {i + 1}/{args.runs}: " + ", ".join(
                    f"{name} {v[-1]:.2f}x" for name, v in speeds.items()), flush=True)
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            print(f"compare: error: {exc}", file=sys.stderr)
            return 1
    for name, values in speeds.items():
        print(f"{name}: median {statistics.median(values):.2f}x (min {min(values):.2f}, "
              f"max {max(values):.2f}) over {len(values)} flights")
    return 0


if __name__ == "__main__":
    sys.exit(main())
