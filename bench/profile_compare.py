"""Two commits' CPU per step, function by function, in place: ``step_profile.py`` flown from each,
alternately, each function's figure divided by a gauge's (a function neither commit changed).

    python bench/profile_compare.py BASE [HEAD] [--runs 4] [--gauge autopilot:Commander.update]
                                    [--scenario seed] [--fast] [--log] [--duration S]

Whole flights cannot resolve a change of a few per cent on a host whose speed swings within
seconds (``compare.py``): the pair's speed moves with the host, and so does every function's
cost. In the same flight the host's speed divides out of a ratio between two functions, so a
function's cost over the gauge's says what the code changed, flight by flight. Each commit is
exported (``git archive``; HEAD defaults to the working tree) and gets this tree's
``step_profile.py`` (the same probes for both), then the two fly alternately ``--runs`` times.

Printed, per process and probed function (inclusive figures, each with its probe's cost):
the median µs per step from each commit, the median ratio to the gauge from each, and how
much that ratio changed. A function that is in one commit only shows in that one's columns.
The gauge must be a function that both commits run unchanged: its own row reads 1.000.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from compare import ROOT, export  # noqa: E402

FLIGHT_TIMEOUT_S = 600.0


def profile(tree: Path, out: Path, args) -> dict:
    """One ``step_profile.py --json`` flight from ``tree``; its figures."""
    cmd = [sys.executable, str(tree / "bench" / "step_profile.py"), "--json", str(out),
           "--scenario", args.scenario]
    cmd += ["--fast"] if args.fast else []
    cmd += ["--log"] if args.log else []
    cmd += ["--duration", repr(args.duration)] if args.duration else []
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=FLIGHT_TIMEOUT_S,
                          cwd=str(tree))
    if done.returncode != 0 or not out.is_file():
        raise RuntimeError(f"the profiled flight from {tree} failed: "
                           f"{(done.stdout + done.stderr).strip()[-2000:]}")
    return json.loads(out.read_text())


def per_step(figures: dict) -> dict[tuple[str, str], float]:
    """(process, function) -> CPU µs per step in one flight's figures."""
    steps = figures["steps"]
    return {(role, label): ns / 1e3 / steps
            for role, table in figures["roles"].items() for label, (ns, calls) in table.items()
            if calls}


def table(runs: dict[str, list[dict]], gauge: tuple[str, str]) -> list[str]:
    """The printed rows: per function, each commit's median µs per step and median ratio to the
    gauge (flight by flight), and the ratio's change from the first commit to the second."""
    names = list(runs)
    steps = {name: [per_step(f) for f in figures] for name, figures in runs.items()}
    for name, flights in steps.items():
        if any(gauge not in flight for flight in flights):
            raise ValueError(f"the gauge {gauge[0]}:{gauge[1]} was not called in every flight "
                             f"from {name}")
    keys = sorted({key for flights in steps.values() for flight in flights for key in flight},
                  key=lambda k: (k[0], -statistics.median(
                      [f.get(k, 0.0) for fl in steps.values() for f in fl])))
    out = [f"| process | function | µs/step {names[0]} | µs/step {names[1]} | "
           f"/gauge {names[0]} | /gauge {names[1]} | change |", "|---|---|---|---|---|---|---|"]
    for key in keys:
        cells, ratios = [], []
        for name in names:
            mine = [f[key] for f in steps[name] if key in f]
            cells.append(f"{statistics.median(mine):.2f}" if mine else "")
            ratio = [f[key] / f[gauge] for f in steps[name] if key in f]
            ratios.append(statistics.median(ratio) if ratio else None)
        change = (f"{(ratios[1] / ratios[0] - 1.0) * 100.0:+.1f} %"
                  if ratios[0] and ratios[1] is not None else "")
        shown = [f"{r:.3f}" if r is not None else "" for r in ratios]
        out.append(f"| {key[0]} | {key[1]} | {cells[0]} | {cells[1]} | {shown[0]} | {shown[1]} "
                   f"| {change} |")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench/profile_compare.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("base", help="the commit before (any git revision)")
    p.add_argument("head", nargs="?", default=None,
                   help="the commit after (default: the working tree)")
    p.add_argument("--runs", type=int, default=4, help="profiled flights from each (default 4)")
    p.add_argument("--gauge", default="autopilot:Commander.update", metavar="PROCESS:FUNCTION",
                   help="the function both commits run unchanged (default "
                        "autopilot:Commander.update; step_profile.py's labels)")
    p.add_argument("--scenario", default="seed")
    p.add_argument("--fast", action="store_true", help="fly `sitl demo --fast`")
    p.add_argument("--log", action="store_true", help="with the telemetry log")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="fly only the first S seconds of the scenario")
    args = p.parse_args(argv)
    if args.head == args.base:
        p.error("BASE and HEAD are the same commit: give two (or BASE alone, against the "
                "working tree)")
    role, _, label = args.gauge.partition(":")
    if not label:
        p.error(f"--gauge {args.gauge!r}: expected PROCESS:FUNCTION, e.g. "
                "autopilot:Commander.update")
    with tempfile.TemporaryDirectory(prefix="bench-profile-compare-") as tmp:
        trees = {args.base: export(args.base, Path(tmp) / "base")}
        head = args.head or "working tree"
        trees[head] = ROOT if args.head is None else export(args.head, Path(tmp) / "head")
        for tree in trees.values():  # the same probes for both
            if tree != ROOT:
                shutil.copy2(ROOT / "bench" / "step_profile.py", tree / "bench" / "step_profile.py")
        runs: dict[str, list[dict]] = {name: [] for name in trees}
        try:
            for i in range(args.runs):
                for k, (name, tree) in enumerate(trees.items()):
                    figures = profile(tree, Path(tmp) / f"run{i}_{k}.json", args)
                    runs[name].append(figures)
                print(f"run {i + 1}/{args.runs}: " + ", ".join(
                    f"{name} {v[-1]['speed_factor']:.2f}x with the probes"
                    for name, v in runs.items()), flush=True)
            rows = table(runs, (role, label))
        except (RuntimeError, ValueError, subprocess.TimeoutExpired) as exc:
            print(f"profile_compare: error: {exc}", file=sys.stderr)
            return 1
    print(f"\nmedians over {args.runs} flights each; gauge {role}:{label}")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
