"""``sitl``: run the simulation.

    sitl                                      # the SITL pair, landed at the origin, as PX4 SITL
    sitl --scenario seed --speed 1            # the seed's start: in the air, flying OFFBOARD
    sitl demo --json out.json                 # the seed flown over UDP by `gcs lissajous`
    sitl demo --px4-api --scenario seed_gps   # the pair over PX4's simulator API (TCP)
    sitl simulate --scenario seed --json out.json   # in one process, no sockets
    sitl simulate --scenario my.toml --set controller.eps2_rad_s=0.7
    sitl campaign robustness --flights 1000   # many flights on all cores: results and summary
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from autopilot.udp import API_REMOTE_PORT_BASE, GCS_REMOTE_PORT_BASE
from gcs_tools.metrics import (claims_passed, claims_table, comparison_table, compute_metrics,
                                format_value)
from sitl.runner import run_inprocess
from sitl_plant.scenario import builtin_scenarios, load_scenario, merge_tables, parse_override


def _load(args) -> object:
    overrides: dict = {}
    for text in args.set or []:
        overrides = merge_tables(overrides, parse_override(text))
    return load_scenario(args.scenario, overrides or None)


def report(metrics: dict, heading: str, speed_factor: float, how: str,
           json_path: str | None, extra_keys: tuple[str, ...] = ()) -> None:
    """Print the claims table (plus ``extra_keys`` rows) and write the JSON file if asked."""
    print(heading)
    print(claims_table(metrics))
    for key in extra_keys:
        print(f"| `{key}` | {format_value(metrics[key])} |")
    ok = claims_passed(metrics)
    print(f"\nseed claims: {'all pass' if ok else 'NOT all met'}; "
          f"speed {speed_factor:.2f}x real time ({how})")
    if json_path:
        Path(json_path).write_text(json.dumps(metrics, indent=2) + "\n")
        print(f"wrote {json_path}")


TRUTH_RUN_SETS = ('estimator.kind="truth"', 'controller.rate_ff_source="demand"')
"""The truth-state run beside a flight on the estimate: the same scenario on the true state, with
the seed's rate feed-forward (differenced from the force demand: on the exact state it has no
noise to amplify, and the reference feed-forward that an estimate needs costs it a limit cycle at
quad_x's ε1; README, "Flying on sensors")."""


def cmd_simulate(args) -> int:
    scenario = _load(args)
    try:
        result = run_inprocess(scenario, fast=args.fast)
    except ValueError as exc:
        if not args.fast:
            raise
        print(f"sitl simulate: --fast: {exc}", file=sys.stderr)
        return 2
    metrics = compute_metrics(result.samples, wall_time_s=result.wall_time_s,
                              transport=result.transport, scenario=scenario.name)
    report(metrics, f"scenario {scenario.name}: {scenario.description}",
           metrics["sim_time_s"] / metrics["wall_time_s"], "in-process", args.json)
    if scenario.estimator != "truth" and not args.no_truth_run:
        # the same flight on the true state, for the table beside it
        truth_args = argparse.Namespace(**vars(args))
        truth_args.set = [*(args.set or []), *TRUTH_RUN_SETS]
        truth = run_inprocess(_load(truth_args), fast="auto" if args.fast else False)
        truth_metrics = compute_metrics(truth.samples, wall_time_s=truth.wall_time_s,
                                        transport=truth.transport, scenario=scenario.name)
        print(f"\nthe same flight on the estimate ({scenario.estimator}) and on the true state "
              f"(--set {' --set '.join(TRUTH_RUN_SETS)}: the truth world's own feed-forward):")
        print(comparison_table({scenario.estimator: metrics, "truth": truth_metrics}))
        if args.json:
            metrics["truth_state_run"] = truth_metrics
            Path(args.json).write_text(json.dumps(metrics, indent=2) + "\n")
    return 0


def cmd_run(args) -> int:
    import threading

    from sitl.supervisor import Pair, install_stop_handlers
    stop = threading.Event()
    install_stop_handlers(stop)
    from sitl.supervisor import busy_cpus, pick_cpu
    cpu = (busy_cpus(args.cpu, args.instance) if args.busy_wait
           else pick_cpu(args.cpu, args.instance))
    extra = ["--gcs-bind", args.bind] if args.bind else []
    scratch = None
    if args.free_ports and args.data_dir is None:
        import tempfile
        scratch = tempfile.TemporaryDirectory(prefix="sitl-data-")  # fresh parameters, no clutter
        args.data_dir = scratch.name
    signed = args.signing_passphrase_file
    if args.free_ports:
        pair = Pair(args.scenario, instance=args.instance, speed=args.speed, plant_port=0,
                    gcs_port=0, gcs_remote="none", api_port=0, api_remote="none",
                    data_dir=args.data_dir, autopilot_extra=extra, cpu=cpu,
                    signing_passphrase_file=signed, px4_api=args.px4_api, fast=args.fast,
                    busy_wait=args.busy_wait)
    else:
        pair = Pair(args.scenario, instance=args.instance, speed=args.speed,
                    data_dir=args.data_dir, autopilot_extra=extra, cpu=cpu,
                    signing_passphrase_file=signed, px4_api=args.px4_api, fast=args.fast,
                    busy_wait=args.busy_wait)
    i = args.instance
    print(f"sitl: sitl-plant pid {pair.plant.proc.pid}, autopilot pid "
          f"{pair.autopilot.proc.pid}", flush=True)
    if args.px4_api:
        print(f"sitl: the pair talks PX4's simulator API over tcp "
              f"{pair.sim_address[0]}:{pair.sim_address[1]}", flush=True)
    if args.free_ports:
        print(f"sitl: pair running (system id {i + 1}); ground-station link udp "
              f"{pair.gcs_address[0]}:{pair.gcs_address[1]}, offboard-API link udp "
              f"{pair.api_address[0]}:{pair.api_address[1]} (nothing sent unasked)", flush=True)
    else:
        gcs_remote, api_remote = GCS_REMOTE_PORT_BASE + i, API_REMOTE_PORT_BASE + i
        gcs_flag = f" --instance {i}" if i else ""
        print(f"sitl: pair running (system id {i + 1}). Ground stations: the autopilot sends to "
              f"udp 127.0.0.1:{gcs_remote} (QGroundControl; MAVProxy --master=udp:127.0.0.1:"
              f"{gcs_remote}) and to udp 127.0.0.1:{api_remote} (MAVSDK udpin://0.0.0.0:"
              f"{api_remote}); it answers every address that talks to it on udp "
              f"{pair.gcs_address[0]}:{pair.gcs_address[1]} (gcs watch{gcs_flag}, and every "
              f"gcs command) and {pair.api_address[0]}:{pair.api_address[1]}. "
              "Ctrl-C stops both.", flush=True)
    name, code = pair.watch(stop)
    if name == "sitl":
        print("sitl: stopped both processes", flush=True)
        return 0
    print(f"sitl: {name} exited with status {code}; stopped the other", flush=True)
    return code or 1


def _gcs_cpu(text: str):
    """``sitl demo --gcs-cpu``: "auto", "same" (with the pair: None) or a CPU number."""
    if text in ("auto", "same"):
        return "auto" if text == "auto" else None
    import os
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"--gcs-cpu {text!r}: expected auto, same or a CPU number") from None
    allowed = sorted(os.sched_getaffinity(0))
    if value not in allowed:
        raise ValueError(f"--gcs-cpu {value}: not one of the CPUs available here {allowed}")
    return value


def cmd_demo(args) -> int:
    from sitl.demo import run_demo
    gcs_cpu = _gcs_cpu(args.gcs_cpu)
    from sitl.supervisor import busy_cpus, pick_cpu
    cpu = busy_cpus(args.cpu) if args.busy_wait else pick_cpu(args.cpu)  # refused: nothing written
    if args.busy_wait and args.px4_api:
        raise ValueError("--busy-wait works on this project's own UDP link, not --px4-api")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "flight.tlog"
    metrics, _ = run_demo(args.scenario, gcs_rate_hz=args.rate,
                          echo=False if args.quiet else sys.stdout, log_path=log_path,
                          cpu=cpu, gcs_cpu=gcs_cpu,
                          signing_passphrase_file=args.signing_passphrase_file,
                          px4_api=args.px4_api, fast=args.fast, busy_wait=args.busy_wait)
    link = "PX4's simulator API (TCP)" if args.px4_api else "UDP"
    source = ("the trajectory onboard" if args.px4_api
              else f"gcs lissajous at {args.rate:g} Hz")
    report(metrics, f"scenario {metrics['scenario']} over {link} (lockstep, full speed, "
                    f"{source})", metrics["speed_factor"],
           f"over {link}, from the first target; t = 0 held "
           f"{metrics['held_start_s']:.3f} s before it", args.json,
           ("lost_datagrams", "speed_factor", "held_start_s"))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    print(f"telemetry log {log_path}")
    from gcs_tools.report import load_tlog, write_report
    try:
        paths = write_report(load_tlog(log_path), out,
                             title=f"sitl demo: scenario {metrics['scenario']}")
    except RuntimeError as exc:  # matplotlib missing: the figures above stand
        print(f"sitl: no report pictures: {exc}", file=sys.stderr)
        return 0
    print("report " + ", ".join(str(p) for p in paths))
    return 0


def cmd_compare(args) -> int:
    from sitl.compare import compare
    kinds = [k for k in (args.controllers or "").split(",") if k] or None
    compare(args.scenarios, kinds, Path(args.out), campaign_flights=args.flights)
    return 0


def cmd_campaign(args) -> int:
    from sitl.campaign import load_spec, run_campaign
    spec = load_spec(args.spec)
    if args.flights is not None:
        spec["flights"] = args.flights
    if args.seed is not None:
        spec["seed"] = args.seed
    if args.duration is not None:
        spec["duration_s"] = args.duration
    if args.reference:
        spec["fast"] = False
    out = args.out or f"campaign-{spec['name']}"
    where = f"Dask scheduler {args.scheduler}" if args.scheduler else (
        f"a local pool of {args.workers} processes" if args.workers else "a local pool, every CPU")
    print(f"campaign {spec['name']}: {spec['flights']} flights of {spec['base']} on {where}, "
          f"results in {out}/", flush=True)
    try:
        done = run_campaign(spec, out, resume=args.resume, scheduler=args.scheduler,
                            workers=args.workers, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"\nsitl: campaign interrupted; the finished flights are in {out}/: continue "
              f"with the same command and --resume", file=sys.stderr)
        return 130
    summary = done["summary"]
    print(summary["text"])
    for note in summary["notes"]:
        print(f"sitl: {note}", file=sys.stderr)
    print(f"\n{len(done['rows'])} flights in {out}/ (results.csv, results.parquet, summary.md); "
          f"this run {done['wall_time_s']:.1f} s")
    if done["lost"]:
        print(f"sitl: {len(done['lost'])} flights lost with their worker; fly them with "
              f"--resume", file=sys.stderr)
        return 1
    return 0


COMMANDS = ("simulate", "demo", "run", "campaign", "compare")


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
    sim.add_argument("--no-truth-run", action="store_true",
                     help="a scenario flown on the estimator: skip the second flight on the "
                          "true state (the table beside it)")
    sim.add_argument("--fast", action="store_true",
                     help="the compiled loop (numba, the fast extra): the same figures bit for "
                          "bit, faster; refused with the reason for a scenario it cannot "
                          "fly (sensors and the onboard estimator, another controller kind)")
    sim.set_defaults(func=cmd_simulate)
    run = sub.add_parser("run", help="the SITL pair (the default command): plant and autopilot "
                                     "over UDP MAVLink, until Ctrl-C")
    run.add_argument("--scenario", default="ground",
                     help="default ground: the seed's vehicle landed and disarmed at the origin, "
                          "waiting for a ground station; seed: in the air, flying OFFBOARD")
    run.add_argument("--data-dir", metavar="DIR", default=None,
                     help="the autopilot's parameters and logs (default per instance, "
                          "$XDG_STATE_HOME/smc-quad-sitl/instance_I)")
    run.add_argument("--cpu", default="auto", metavar="auto|N|none",
                     help="pin the pair's processes to one CPU: auto (default: the CPU instance %% "
                          "the CPUs available), a CPU number, or none. One CPU hands each "
                          "lockstep step over without waking another (faster; bench/README.md). "
                          "With --busy-wait: auto (two CPUs), A,B or none")
    run.add_argument("--bind", metavar="ADDRESS", default=None,
                     help="bind the ground-station links here (default 127.0.0.1)")
    run.add_argument("--signing-passphrase-file", metavar="PATH", default=None,
                     help="MAVLink 2 signing on the ground-station links, the key SHA-256 of "
                          "the passphrase in PATH (as MAVProxy's 'signing setup' and "
                          "QGroundControl): only correctly signed messages command the vehicle. "
                          "Default: unsigned, anyone who reaches the ports can")
    run.add_argument("--speed", type=float, default=1.0,
                     help="N x real time (default 1); 0 runs as fast as possible")
    run.add_argument("--instance", type=int, default=0,
                     help="shifts every port by I; MAVLink system id I + 1")
    run.add_argument("--px4-api", action="store_true",
                     help="the pair over PX4's simulator API (sitl-plant --px4-api, autopilot "
                          "--simulator tcp:HOST:PORT: TCP, HIL_SENSOR/HIL_GPS/"
                          "HIL_STATE_QUATERNION, rotor commands in [0, 1]) instead of this "
                          "project's UDP link; needs a scenario with sensors and rotors "
                          "(seed_gps, ground)")
    run.add_argument("--fast", action="store_true",
                     help="the compiled physics and cascade (sitl-plant --fast, autopilot --fast; "
                          "numba, the fast extra): the same flight bit for bit, less CPU a "
                          "step; the SMC only")
    run.add_argument("--busy-wait", action="store_true",
                     help="the plant and the autopilot wait for each other by polling (sleeping "
                          "only after 2 ms without an answer), each on its own CPU (--cpu auto: "
                          "two CPUs; A,B: those; none: the scheduler's): both CPUs kept busy at "
                          "100 %% while the pair flies, each "
                          "lockstep hand-over in microseconds instead of a scheduler wake-up "
                          "(faster, with two CPUs to spare; bench/README.md). The same flight, "
                          "bit for bit; not with --px4-api")
    run.add_argument("--free-ports", action="store_true",
                     help="bind free ports instead of the instance's (for tests), send nothing "
                          "unasked")
    run.set_defaults(func=cmd_run)
    demo = sub.add_parser("demo", help="fly the seed over UDP with gcs lissajous and print "
                                       "the figures beside the seed's claims")
    demo.add_argument("--scenario", default="seed")
    demo.add_argument("--json", metavar="PATH", help="write the figures to this JSON file")
    demo.add_argument("--rate", type=float, default=50.0, help="ground-station target rate")
    demo.add_argument("--quiet", action="store_true", help="do not echo the processes' output")
    demo.add_argument("--cpu", default="auto", metavar="auto|N|none",
                      help="pin the three processes to one CPU: auto (default: the first CPU "
                           "available), a CPU number, or none. One CPU hands each "
                           "lockstep step over without waking another (faster; bench/README.md). "
                           "With --busy-wait: auto (two CPUs), A,B or none")
    demo.add_argument("--busy-wait", action="store_true",
                      help="the plant and the autopilot wait for each other by polling (sleeping "
                           "only after 2 ms without an answer), each on its own CPU (--cpu auto: "
                           "two CPUs; A,B: those; none: the scheduler's): both CPUs kept busy at "
                           "100 %% while the pair flies, each "
                           "lockstep hand-over in microseconds instead of a scheduler wake-up "
                           "(faster, with two CPUs to spare; bench/README.md). The same flight, "
                           "bit for bit; not with --px4-api")
    demo.add_argument("--gcs-cpu", default="auto", metavar="auto|same|N",
                      help="where gcs lissajous runs: auto (default: another CPU when one is "
                           "idle, else with the pair; with --busy-wait, where the scheduler "
                           "puts it), same (the pair's CPU; the plant's with --busy-wait), or a "
                           "CPU number; "
                           "the flight is the same bit for bit, the pair faster off its CPU")
    demo.add_argument("--signing-passphrase-file", metavar="PATH", default=None,
                      help="MAVLink 2 signing between the autopilot and the demo's gcs "
                           "lissajous, the key SHA-256 of the passphrase in PATH (as sitl run)")
    demo.add_argument("--px4-api", action="store_true",
                      help="the pair over PX4's simulator API (sitl-plant --px4-api, autopilot "
                           "--simulator tcp:HOST:PORT: TCP, HIL_SENSOR/HIL_GPS/"
                           "HIL_STATE_QUATERNION, rotor commands in [0, 1]) instead of this "
                           "project's UDP link; needs a scenario with sensors and rotors "
                           "(seed_gps, ground)")
    demo.add_argument("--fast", action="store_true",
                      help="the compiled physics and cascade (sitl-plant --fast, autopilot --fast; "
                          "numba, the fast extra): the same flight bit for bit, less CPU a "
                          "step; the SMC only")
    demo.add_argument("--out", metavar="DIR", default="sitl-demo",
                      help="where the telemetry log (flight.tlog), the report's pictures and "
                           "claims.md, and metrics.json go (default ./sitl-demo)")
    demo.set_defaults(func=cmd_demo)
    camp = sub.add_parser("campaign", help="fly many in-process flights of a scenario with "
                                           "values drawn or gridded (a campaign spec), on a "
                                           "process pool or a Dask cluster")
    from sitl.campaign import builtin_campaigns
    camp.add_argument("spec", help=f"a built-in campaign ({', '.join(builtin_campaigns())}) or a "
                                   ".toml spec (sitl/campaign.py says the format)")
    camp.add_argument("--flights", type=int, help="override the spec's number of flights")
    camp.add_argument("--seed", type=int, help="override the spec's master seed")
    camp.add_argument("--duration", type=float, metavar="S",
                      help="override every flight's duration_s")
    camp.add_argument("--out", metavar="DIR",
                      help="results directory (default ./campaign-NAME)")
    camp.add_argument("--resume", action="store_true",
                      help="continue the campaign in --out: keep its finished flights, fly the "
                           "rest")
    camp.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                      help="fly on this Dask scheduler's workers (pip install "
                           "'smc-quad-sitl[cluster]') instead of the local pool")
    camp.add_argument("--workers", type=int, help="local pool size (default every CPU)")
    camp.add_argument("--quiet", action="store_true", help="no progress bar")
    camp.add_argument("--reference", action="store_true",
                      help="fly every flight on the pure-Python reference loop (default: the "
                           "compiled loop where it can fly the flight and numba is installed; "
                           "the rows are the same bit for bit, the flights faster)")
    camp.set_defaults(func=cmd_campaign)
    cmp_ = sub.add_parser("compare", help="fly scenarios under every controller (the seed's SMC "
                                          "and the others registered) and print the figures "
                                          "side by side")
    cmp_.add_argument("scenarios", nargs="*", default=["seed", "quad_x"],
                      help="scenarios or campaigns (built-in names or .toml paths; default: "
                           "seed quad_x)")
    cmp_.add_argument("--controllers", metavar="KIND,KIND", default=None,
                      help="controller kinds to fly (default: every registered one)")
    cmp_.add_argument("--out", metavar="DIR", default="sitl-compare",
                      help="where the error curves go (compare_SCENARIO.png), and the "
                           "campaigns' results (campaign-NAME-KIND/)")
    cmp_.add_argument("--flights", type=int, default=40,
                      help="a campaign's flights per controller (default 40)")
    cmp_.set_defaults(func=cmd_compare)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in COMMANDS and argv[0] not in ("-h", "--help")):
        argv.insert(0, "run")  # `sitl --scenario seed --speed 1` runs the pair
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, RuntimeError, TimeoutError) as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
