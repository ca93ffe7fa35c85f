"""``gcs``: ground-station tools that talk MAVLink 2 to a running autopilot.

    gcs lissajous                                   # listen on udp 14550, as QGroundControl does
    gcs lissajous --master udpout:127.0.0.1:18570   # or call the autopilot's own port
    gcs lissajous --instance 1 --z-direction up --duration 30

Connection strings as MAVProxy's: ``udpin:HOST:PORT`` listens and answers whoever sends
(the autopilot sends to 14550 + instance unasked); ``udpout:HOST:PORT`` sends first.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from pymavlink.dialects.v20 import common as mavlink2

from autopilot.codec import Codec
from autopilot.trajectory import Lissajous
from autopilot.udp import UdpEndpoint, parse_address, wait_readable

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
GCS_PORT_BASE = 14550
CONNECT_TIMEOUT_S = 30.0
LINK_TIMEOUT_S = 5.0
MSG_HEARTBEAT = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
CLOCK_MESSAGES = {mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                  mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION}


class Link:
    """One MAVLink 2 link to one vehicle, from a MAVProxy-style connection string."""

    def __init__(self, master: str) -> None:
        kind, _, rest = master.partition(":")
        if kind not in ("udpin", "udpout") or not rest:
            raise ValueError(f"--master {master!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
        address = parse_address(rest)
        self.codec = Codec(GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        if kind == "udpin":
            self.endpoint = UdpEndpoint(address[0], address[1])
            self.peer = None
        else:
            self.endpoint = UdpEndpoint("127.0.0.1" if address[0].startswith("127.") else "0.0.0.0")
            self.peer = address
        self.system_id: int | None = None
        self.vehicle_time_ms: int | None = None
        self.last_heard = time.monotonic()

    def send(self, data: bytes) -> None:
        if self.peer is not None:
            self.endpoint.send(data, self.peer)

    def heartbeat(self) -> None:
        self.send(self.codec.encode_heartbeat(type=mavlink2.MAV_TYPE_GCS,
                                              autopilot=mavlink2.MAV_AUTOPILOT_INVALID))

    def poll(self, timeout_s: float) -> list:
        """Messages received within ``timeout_s``; learns the vehicle's address, id, clock."""
        out = []
        if not wait_readable([self.endpoint], timeout_s):
            return out
        got = self.endpoint.recv()
        while got is not None:
            data, addr = got
            for msg in self.codec.parse(data):
                if msg.get_srcComponent() != mavlink2.MAV_COMP_ID_AUTOPILOT1:
                    continue
                self.peer = addr
                self.system_id = msg.get_srcSystem()
                self.last_heard = time.monotonic()
                if msg.get_msgId() in CLOCK_MESSAGES:
                    self.vehicle_time_ms = msg.time_boot_ms
                out.append(msg)
            got = self.endpoint.recv()
        return out

    def wait_vehicle(self, timeout_s: float) -> None:
        """Until a heartbeat and the vehicle's clock have been seen (raise TimeoutError)."""
        deadline = time.monotonic() + timeout_s
        next_hb = 0.0
        seen_hb = False
        while not (seen_hb and self.vehicle_time_ms is not None):
            now = time.monotonic()
            if now >= deadline:
                raise TimeoutError(f"no vehicle heard within {timeout_s:g} s")
            if now >= next_hb:
                self.heartbeat()
                next_hb = now + 1.0
            for msg in self.poll(min(0.2, deadline - now)):
                seen_hb = seen_hb or msg.get_msgId() == MSG_HEARTBEAT


def cmd_lissajous(args) -> int:
    link = Link(args.master or f"udpin:127.0.0.1:{GCS_PORT_BASE + args.instance}")
    z_rate = abs(args.z_rate) * (1.0 if args.z_direction == "down" else -1.0)
    origin = tuple(float(x) for x in args.origin.split(","))
    if len(origin) != 3:
        raise ValueError("--origin takes three numbers: north,east,down in metres")
    trajectory = Lissajous(z_rate_m_s=z_rate, origin_m=origin, yaw_rad=math.radians(args.yaw))
    if not args.rate > 0:
        raise ValueError("--rate must be > 0")
    try:
        link.wait_vehicle(args.connect_timeout)
    except TimeoutError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        return 1
    t0_s = link.vehicle_time_ms / 1000.0 if args.t0 is None else args.t0
    period_ms = round(1000.0 / args.rate)
    lead_ms = round(args.lead * period_ms)
    first_ms = math.ceil(t0_s * 1000.0 / period_ms) * period_ms
    next_ms = first_ms
    end_ms = round((t0_s + args.duration) * 1000.0)
    sent = 0
    print(f"gcs: flying the Lissajous on system {link.system_id} from t = {t0_s:.3f} s for "
          f"{args.duration:g} s, {args.rate:g} Hz targets", flush=True)
    next_hb = 0.0
    worst_after_3s_m = 0.0
    while True:
        now = time.monotonic()
        if now >= next_hb:
            link.heartbeat()
            next_hb = now + 1.0
        if now - link.last_heard > LINK_TIMEOUT_S:
            print(f"gcs: error: vehicle silent for {LINK_TIMEOUT_S:g} s", file=sys.stderr)
            return 1
        vehicle_ms = link.vehicle_time_ms
        while next_ms <= min(vehicle_ms + lead_ms, end_ms):
            sp = trajectory.setpoint(next_ms / 1000.0 - t0_s)
            link.send(link.codec.encode_set_position_target_local_ned(
                next_ms, link.system_id, mavlink2.MAV_COMP_ID_AUTOPILOT1, sp))
            sent += 1
            next_ms += period_ms
        if vehicle_ms >= end_ms:
            break
        for msg in link.poll(0.5):
            if msg.get_msgId() != mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                continue
            t_s = msg.time_boot_ms / 1000.0 - t0_s
            if 3.0 <= t_s <= args.duration:
                _, position, _ = Codec.decode_local_position_ned(msg)
                target = trajectory.setpoint(t_s).position_m
                error = math.dist(position, target)
                worst_after_3s_m = max(worst_after_3s_m, error)
    print(f"gcs: sent {sent} targets; vehicle at t = {link.vehicle_time_ms / 1000.0:.3f} s; "
          f"largest tracking error after the first 3 s (from telemetry): "
          f"{worst_after_3s_m * 1000.0:.3f} mm", flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gcs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    lis = sub.add_parser("lissajous", help="stream the seed's Lissajous as position targets")
    lis.add_argument("--master", help="udpin:HOST:PORT or udpout:HOST:PORT "
                                      f"(default udpin:127.0.0.1:{GCS_PORT_BASE} + instance)")
    lis.add_argument("--instance", type=int, default=0)
    lis.add_argument("--rate", type=float, default=50.0, help="targets per simulated second")
    lis.add_argument("--duration", type=float, default=20.0, help="simulated seconds to fly")
    lis.add_argument("--origin", default="0,0,0", help="trajectory origin north,east,down (m)")
    lis.add_argument("--z-direction", choices=("down", "up"), default="down",
                     help="the seed's z = 0.5 t points down (NED); 'up' climbs")
    lis.add_argument("--z-rate", type=float, default=0.5, help="vertical speed (m/s)")
    lis.add_argument("--yaw", type=float, default=0.0, help="desired yaw (deg)")
    lis.add_argument("--t0", type=float, default=None,
                     help="vehicle time (s) of the trajectory's t = 0 (default: now)")
    lis.add_argument("--lead", type=float, default=10.0,
                     help="send each target this many periods before it is due (default 10): "
                          "the autopilot queues them, so a late delivery changes nothing")
    lis.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S)
    lis.set_defaults(func=cmd_lissajous)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"gcs: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
