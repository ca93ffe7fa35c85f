"""``gcs``: ground-station tools that talk MAVLink 2 to a running autopilot (PX4 semantics).

    gcs watch                                       # in one terminal, while in another:
    gcs arm && gcs takeoff --alt 1.5 --wait
    gcs mode POSCTL
    gcs land --wait
    gcs param get SMC_K1 && gcs param set SMC_K1 3.0
    gcs watch --instance 1                          # the pair started with sitl --instance 1
    gcs watch --master udpin:127.0.0.1:14550        # listen there instead (one process can)

Every command calls the autopilot's own ground-station port by default (udpout:127.0.0.1:18570
+ instance), which answers every address that talks to it: any number of gcs commands run side
by side, and udp 14550 + instance stays free for QGroundControl or MAVProxy, as with PX4 SITL.
Each sends a GCS HEARTBEAT once a second, so even one that only listens (watch, record) stays
heard. Connection strings as MAVProxy's: ``udpout:HOST:PORT`` sends first; ``udpin:HOST:PORT``
listens and answers whoever sends.
Exit status: 0 done, 1 refused by the vehicle or timed out, 2 usage error.
"""

from __future__ import annotations

import argparse
import sys

from autopilot.signing import key_from_file
from gcs_tools import commands
from gcs_tools.client import (INSTANCE_HELP, MASTER_HELP, MASTER_METAVAR, ParamError, Vehicle,
                              default_master)

try:
    from gcs_tools import report as _report_module
except ImportError as exc:  # only while gcs_tools/report.py does not exist yet
    if exc.name != "gcs_tools.report":
        raise
    _report_module = None

DEFAULT_TIMEOUT_S = 30.0
_RAW = argparse.RawDescriptionHelpFormatter


def _common(timeout_flags=("--timeout",)) -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    group = common.add_argument_group("connection")
    group.add_argument("--master", metavar=MASTER_METAVAR, help=MASTER_HELP)
    group.add_argument("--instance", type=int, default=0, metavar="I", help=INSTANCE_HELP)
    group.add_argument(*timeout_flags, dest="timeout", type=float, default=DEFAULT_TIMEOUT_S,
                       metavar="S", help="bound on every wait: the vehicle's heartbeat, each "
                                         f"acknowledgement, --wait (default {DEFAULT_TIMEOUT_S:g})")
    group.add_argument("--signing-passphrase-file", metavar="PATH", default=None,
                       help="sign with MAVLink 2 signing, the key SHA-256 of the passphrase in "
                            "PATH (the vehicle's --signing-passphrase-file); unsigned or "
                            "wrongly signed messages from the vehicle are then ignored")
    return common


def _sub(sub, name: str, common, help: str, epilog: str, func) -> argparse.ArgumentParser:
    p = sub.add_parser(name, parents=[common], help=help, description=help,
                       epilog="examples:\n" + epilog, formatter_class=_RAW)
    p.set_defaults(func=func, takes_vehicle=True)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs", description=__doc__, formatter_class=_RAW)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = _common()

    p = _sub(sub, "watch", common, "print the vehicle's state, one line per period",
             "  gcs watch                      # 2 lines a second until Ctrl-C (exit 0)\n"
             "  gcs watch --count 3 --rate 10\n"
             "  gcs watch --master udpin:127.0.0.1:14550   # listen as QGroundControl (alone)\n"
             "columns: sim time, mode, armed, landed state, position NED (m), target (m), "
             "|position - target|.\nIt sends nothing but a GCS HEARTBEAT once a second, which "
             "keeps it one of the\nautopilot's peers (a peer silent for 10 s is forgotten).",
             commands.cmd_watch)
    p.add_argument("--count", type=int, default=None, metavar="N", help="stop after N lines")
    p.add_argument("--rate", type=float, default=2.0, metavar="HZ",
                   help="lines per wall-clock second (default 2)")

    p = _sub(sub, "arm", common, "arm the vehicle (MAV_CMD_COMPONENT_ARM_DISARM)",
             "  gcs arm\n  gcs arm --force                # skip the pre-arm checks (21196)",
             commands.cmd_arm)
    p.add_argument("--force", action="store_true", help="force: bypass the vehicle's checks")
    p.add_argument("--wait-ready", type=float, default=60.0, metavar="S",
                   help="refused because its estimator is not ready yet (\"Preflight Fail: "
                        "...\": still aligning), ask again every second for up to S wall "
                        "seconds; 0: ask once (default 60)")
    p = _sub(sub, "disarm", common, "disarm the vehicle (MAV_CMD_COMPONENT_ARM_DISARM)",
             "  gcs disarm\n  gcs disarm --force             # even in the air: it falls",
             commands.cmd_disarm)
    p.add_argument("--force", action="store_true", help="force: disarm even when flying")

    p = _sub(sub, "mode", common, "switch the flight mode (MAV_CMD_DO_SET_MODE, PX4 modes)",
             "  gcs mode POSCTL\n  gcs mode AUTO.LOITER           # or HOLD, LOITER\n"
             "  gcs mode OFFBOARD              # refused unless setpoints are streaming\n"
             "modes: " + ", ".join(m.px4_name for m in commands.FlightMode), commands.cmd_mode)
    p.add_argument("name", metavar="NAME", help="POSCTL, OFFBOARD, AUTO.TAKEOFF, AUTO.LOITER "
                                                "(HOLD), AUTO.LAND; any case")

    p = _sub(sub, "takeoff", common, "take off (MAV_CMD_NAV_TAKEOFF)",
             "  gcs takeoff                    # to MIS_TAKEOFF_ALT\n"
             "  gcs takeoff --alt 1.5 --wait   # 1.5 m above home, wait until there",
             commands.cmd_takeoff)
    p.add_argument("--alt", type=float, default=None, metavar="M",
                   help="altitude above home in metres (default: the vehicle's MIS_TAKEOFF_ALT)")
    p.add_argument("--wait", action="store_true",
                   help="wait until within 0.2 m of the altitude (bounded by --timeout)")

    p = _sub(sub, "land", common, "land where the vehicle is (MAV_CMD_NAV_LAND)",
             "  gcs land\n  gcs land --wait                # until on the ground or disarmed",
             commands.cmd_land)
    p.add_argument("--wait", action="store_true",
                   help="wait until disarmed or landed (bounded by --timeout)")

    p = sub.add_parser("param", help="list, read and set the vehicle's parameters",
                       description="list, read and set the vehicle's parameters (PX4: integer "
                                   "parameters travel bytewise)",
                       epilog="examples:\n  gcs param list\n  gcs param get SMC_K1\n"
                              "  gcs param set SMC_K1 3.0", formatter_class=_RAW)
    psub = p.add_subparsers(dest="param_command", required=True, metavar="ACTION")
    q = _sub(psub, "list", common, "every parameter, by index (PARAM_REQUEST_LIST)",
             "  gcs param list\n  gcs param list --json > params.json",
             commands.cmd_param_list)
    q.add_argument("--json", action="store_true", help="print one JSON object name -> value")
    q = _sub(psub, "get", common, "one parameter (PARAM_REQUEST_READ)",
             "  gcs param get MIS_TAKEOFF_ALT", commands.cmd_param_get)
    q.add_argument("name", metavar="NAME", help="up to 16 characters, e.g. SMC_K1")
    q = _sub(psub, "set", common, "set one parameter (PARAM_SET; exit 1 if the vehicle refuses)",
             "  gcs param set SMC_K1 3.0\n  gcs param set MIS_TAKEOFF_ALT 2.5",
             commands.cmd_param_set)
    q.add_argument("name", metavar="NAME", help="up to 16 characters, e.g. SMC_K1")
    q.add_argument("value", metavar="VALUE", help="a number (an integer for integer parameters)")

    lis = _sub(sub, "lissajous", _common(("--timeout", "--connect-timeout")),
               "stream the seed's Lissajous as position targets",
               "  gcs lissajous --duration 20\n"
               "  gcs lissajous --instance 1 --t0 0          # the pair of sitl --instance 1\n"
               "  gcs lissajous --takeover --z-direction up   # OFFBOARD + arm, then fly",
               commands.cmd_lissajous)
    lis.add_argument("--rate", type=float, default=50.0, help="targets per simulated second")
    lis.add_argument("--duration", type=float, default=20.0,
                     help="simulated seconds to fly; done when the vehicle's clock shows the "
                          "end, or, every target sent, once its clock has stood still for "
                          f"{commands.END_CLOCK_WAIT_S:g} s (the telemetry of the end lost)")
    lis.add_argument("--origin", default="0,0,0", help="trajectory origin north,east,down (m)")
    lis.add_argument("--z-direction", choices=("down", "up"), default="down",
                     help="the seed's z = 0.5 t points down (NED); 'up' climbs")
    lis.add_argument("--z-rate", type=float, default=0.5, help="vertical speed (m/s)")
    lis.add_argument("--yaw", type=float, default=0.0, help="desired yaw (deg)")
    lis.add_argument("--t0", type=float, default=None,
                     help="vehicle time (s) of the trajectory's t = 0 (default: now; with "
                          "--takeover: once the vehicle is in OFFBOARD and armed)")
    lis.add_argument("--lead", type=float, default=10.0,
                     help="send each target this many periods before it is due (default 10): "
                          "the autopilot queues them, so a late delivery changes nothing")
    lis.add_argument("--telemetry-rate", type=float, default=None, metavar="HZ",
                     help="ask the vehicle for LOCAL_POSITION_NED and ATTITUDE_QUATERNION (the "
                          "offboard-API link's 50 Hz streams) at HZ on this link "
                          "(MAV_CMD_SET_MESSAGE_INTERVAL; the link keeps the rate, as PX4's "
                          "does, until asked again); the targets' lead grows by the clock's "
                          "longer period. Default: the vehicle's rates as they are")
    lis.add_argument("--ramp", type=float, default=2.0, metavar="S",
                     help="with --takeover: ease into the trajectory over S seconds (its clock "
                          "speeds up from 0 on a quintic), so the hover joins it without a step "
                          "in velocity; 0 starts it at full speed (default 2)")
    lis.add_argument("--progress", action="store_true",
                     help="print 'gcs: progress N / DURATION s' lines (for a parent process); "
                          "on a terminal a progress bar is drawn anyway")
    lis.add_argument("--takeover", action="store_true",
                     help="stream the start point, after 0.5 s switch the vehicle to OFFBOARD "
                          "and arm it if disarmed, then fly")

    if _report_module is not None:
        _report_module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "takes_vehicle", False):  # registered elsewhere (gcs_tools.report)
        return args.func(args)
    echo = sys.stderr if getattr(args, "json", False) else sys.stdout
    key = None
    if getattr(args, "signing_passphrase_file", None):
        try:
            key = key_from_file(args.signing_passphrase_file)
        except (OSError, ValueError) as exc:
            print(f"gcs: error: signing passphrase: {exc}", file=sys.stderr)
            return 2
    master = args.master or default_master(args.instance)
    try:
        vehicle = Vehicle(master, echo=echo, signing_key=key)
    except ValueError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"gcs: error: cannot open {master}: {exc}", file=sys.stderr)
        return 1
    try:
        return args.func(args, vehicle)
    except ValueError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        return 2
    except (TimeoutError, ParamError) as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        vehicle.close()


if __name__ == "__main__":
    sys.exit(main())
