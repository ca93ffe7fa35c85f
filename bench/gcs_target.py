"""A ground-station position target's way through the autopilot, µs, in a hot loop.

    .venv/bin/python bench/gcs_target.py [--targets 3000] [--runs 5]

``sitl demo``'s ``gcs lissajous`` sends a SET_POSITION_TARGET_LOCAL_NED every 20 ms of
simulated time (one per ten 2 ms steps), stamped 280 ms ahead of the vehicle's clock. Here one
datagram at a time goes over loopback to a real ``AutopilotProcess``'s offboard-API link (the
seed's airframe, no plant), which takes it as it does in flight (``drain_link``: the receive,
the parse, the signing gate, the checks, the geofence, ``Commander.on_target``, which queues
it); then, as the clock reaches its stamp, the commander's tracker makes it the active target
(``TargetTracker._activate``). Printed, best of ``--runs``: µs per target of each, and of the
datagram's send and receive alone (the socket's share of the first); ``host_python_ns``
(``bench/run.py``) before and after, which the figures scale with. Run another checkout's copy
to compare trees: it imports the package of the tree it lies in.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(Path(__file__).resolve().parent))

from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot.airframe import load_airframe  # noqa: E402
from autopilot.codec import Codec  # noqa: E402
from autopilot.control.types import VehicleState  # noqa: E402
from autopilot.process import AutopilotProcess  # noqa: E402
from autopilot.udp import UdpEndpoint  # noqa: E402
from run import host_python_ns  # noqa: E402

TARGET_PERIOD_S = 0.02
LEAD_S = 0.28
"""``gcs lissajous``'s in ``sitl demo``: targets 280 ms ahead of the vehicle's clock."""
TYPE_MASK = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
"""What ``gcs lissajous`` sends: position, velocity, acceleration and yaw."""


def main() -> None:
    ap_args = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap_args.add_argument("--targets", type=int, default=3000)
    ap_args.add_argument("--runs", type=int, default=5)
    args = ap_args.parse_args()
    print(f"host_python_ns {host_python_ns():.1f} (before); tree {ROOT}")
    with tempfile.TemporaryDirectory(prefix="bench-target-") as tmp:
        ap = AutopilotProcess(load_airframe("seed"), 0, ("127.0.0.1", 9), ("127.0.0.1", 0), None,
                              ("127.0.0.1", 0), None, 50, False, True, Path(tmp), None)
        try:
            received, activated, alone = fly(ap, args.targets, args.runs)
        finally:
            for link in ap.links:
                link.endpoint.close()
    print(f"per target (best of {args.runs} runs of {args.targets}): received "
          f"(drain_link) {received:.1f} µs, of which the datagram's send and receive alone "
          f"{alone:.1f}; activated (TargetTracker._activate) {activated:.2f} µs")
    print(f"host_python_ns {host_python_ns():.1f} (after)")


def fly(ap: AutopilotProcess, n: int, runs: int) -> tuple[float, float, float]:
    """µs per target of its receive, of its activation and of its datagram's send and receive
    alone, each the best of ``runs``."""
    cmd = ap.commander
    hover = VehicleState((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                         (0.0, 0.0, 0.0))
    cmd.update(0.0, hover, 0.0)
    api = ap.links[1]  # the offboard-API link, as sitl demo's gcs lissajous flies
    targets = cmd.targets
    station, sender = Codec(255, 190), UdpEndpoint()
    best = [float("inf")] * 3
    clock = time.perf_counter
    try:
        for run in range(runs):
            t0_s = run * (n + 100) * TARGET_PERIOD_S
            datas = [station._pack_lean(station._mav.set_position_target_local_ned_encode(
                round((t0_s + LEAD_S + k * TARGET_PERIOD_S) * 1000), 1, 1,
                M.MAV_FRAME_LOCAL_NED, TYPE_MASK, 0.1 * k % 5.0, 0.2, -1.0, 0.3, 0.1, 0.0, 0.01,
                0.02, 0.0, 0.0, 0.0)) for k in range(n)]
            targets.hold((0.0, 0.0, -1.0), 0.0, t0_s)
            targets.received = 0
            queued = []
            received = 0.0
            for k, data in enumerate(datas):
                cmd.now_s = t0_s + k * TARGET_PERIOD_S  # the target lies ahead: queued
                sender.send(data, api.endpoint.address)
                start = clock()
                ap.drain_link(api)
                received += clock() - start
                queued.append(targets._queue.pop())
            if targets.received != n or len(queued) != n:
                raise RuntimeError(f"{targets.received} of {n} targets accepted")
            start = clock()
            for target in queued:
                targets._activate(target, target.stamp_s)
            activated = clock() - start
            start = clock()
            for data in datas:
                sender.send(data, sender.address)
                sender.recv()
            alone = clock() - start
            best = [min(b, x / n * 1e6) for b, x in zip(best, (received, activated, alone))]
    finally:
        sender.close()
    return best[0], best[1], best[2]


if __name__ == "__main__":
    main()
