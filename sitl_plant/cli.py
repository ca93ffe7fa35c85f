"""``sitl``: run the simulation. ``sitl simulate`` flies a scenario in one process, no sockets.

    sitl simulate --scenario seed --json out.json
    sitl simulate --scenario path/to/my.toml --set controller.eps2_rad_s=0.7
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sitl_plant.metrics import claims_passed, claims_table, compute_metrics
from sitl_plant.runner import run_inprocess
from sitl_plant.scenario import builtin_scenarios, load_scenario, parse_override


def _load(args) -> object:
    overrides: dict = {}
    from sitl_plant.scenario import _merge  # one merge rule for files and overrides
    for text in args.set or []:
        overrides = _merge(overrides, parse_override(text))
    return load_scenario(args.scenario, overrides or None)


def cmd_simulate(args) -> int:
    scenario = _load(args)
    result = run_inprocess(scenario)
    metrics = compute_metrics(result.samples, wall_time_s=result.wall_time_s,
                              transport=result.transport, scenario=scenario.name)
    print(f"scenario {scenario.name}: {scenario.description}")
    print(claims_table(metrics))
    ok = claims_passed(metrics)
    print(f"\nseed claims: {'all pass' if ok else 'NOT all met'}; "
          f"speed {metrics['sim_time_s'] / metrics['wall_time_s']:.1f}x real time (in-process)")
    if args.json:
        Path(args.json).write_text(json.dumps(metrics, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sitl", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="fly a scenario in-process (no sockets) and print "
                                          "its figures beside the seed's claims")
    sim.add_argument("--scenario", default="seed",
                     help=f"a built-in name ({', '.join(builtin_scenarios())}) or a .toml path")
    sim.add_argument("--json", metavar="PATH", help="write the figures to this JSON file")
    sim.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                     help="override one scenario value (repeatable), e.g. "
                          "controller.attitude_law=printed")
    sim.set_defaults(func=cmd_simulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
