"""A lossy UDP relay that tests put between two processes of the pair (fault injection).

It binds one UDP socket (``--listen``, 0: a free port) and forwards every datagram from a client
to the target (``--to HOST:PORT``), and every datagram from the target back to the client that
spoke last. Each direction — ``forward`` (client -> target) and ``back`` (target -> client) —
has its own faults (``Faults``), drawn from its own seeded ``numpy.random.Generator``:

- ``loss``: drop the datagram with this probability;
- ``duplicate``: send it twice with this probability;
- ``reorder``: with this probability hold it back and release it right after the next datagram
  of the same direction (or after ``REORDER_HOLD_MAX_S`` of wall time, if none comes);
- ``delay_s`` + ``jitter_s``: send it this long after it arrived (fixed + uniform[0, jitter]);
  datagrams whose delays overlap may overtake each other.

Deterministic given the seed: the decisions for the n-th datagram of a direction depend only on
the seed, the direction and n (four draws per datagram, whatever is configured), so the same
traffic meets the same faults. The counters (``received``, ``forwarded``, ``dropped``,
``duplicated``, ``reordered``, ``delayed``) say what it did, per direction.

``python -m sitl.relay --listen 0 --to 127.0.0.1:4560 --loss 0.3 --seed 1`` prints
``relay: listening on udp HOST:PORT -> ...`` once bound, runs until SIGTERM or SIGINT, and then
prints ``relay: stopped: {json counters}`` (also to ``--summary PATH.json``).
"""

from __future__ import annotations

import argparse
import heapq
import json
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from autopilot.udp import Address, UdpEndpoint, parse_address, wait_readable

REORDER_HOLD_MAX_S = 0.2
"""A datagram held for reordering goes out after this much wall time if no other follows."""
DIRECTIONS = ("forward", "back")


@dataclass(frozen=True, slots=True)
class Faults:
    """What one direction does to its datagrams. Probabilities in [0, 1]; times in seconds."""

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} {value} is not a probability in [0, 1]")
        if self.delay_s < 0.0 or self.jitter_s < 0.0:
            raise ValueError("delay and jitter must be >= 0")


@dataclass(slots=True)
class Counters:
    received: int = 0
    forwarded: int = 0    # datagrams sent on (duplicates included)
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0

    def as_dict(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.__slots__}


@dataclass(slots=True)
class _Direction:
    faults: Faults
    rng: np.random.Generator
    counters: Counters = field(default_factory=Counters)
    held: tuple[bytes, float] | None = None  # (datagram, held since: wall time)


class LossyRelay:
    """The relay. ``target``: (host, port) to forward to. ``forward`` / ``back``: the faults of
    each direction. ``seed``: the generators' seed (each direction draws from its own stream).
    Call ``run()`` (blocks until ``stop()``), or ``start()`` for a daemon thread."""

    def __init__(self, target: Address, forward: Faults = Faults(), back: Faults = Faults(),
                 seed: int = 0, host: str = "127.0.0.1", port: int = 0) -> None:
        self.target = target
        self.endpoint = UdpEndpoint(host, port)
        self.address: Address = self.endpoint.address
        seeds = np.random.SeedSequence(seed).spawn(2)
        self.directions = {name: _Direction(faults, np.random.default_rng(s))
                           for name, faults, s in zip(DIRECTIONS, (forward, back), seeds)}
        self.client: Address | None = None
        self._queue: list[tuple[float, int, bytes, Address]] = []  # (due, order, data, to)
        self._order = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- the faults ----------------------------------------------------------------------------
    def _send_later(self, data: bytes, to: Address, due: float) -> None:
        heapq.heappush(self._queue, (due, self._order, data, to))
        self._order += 1

    def _out(self, d: _Direction, data: bytes, to: Address, now: float, jitter_draw: float) -> None:
        delay = d.faults.delay_s + d.faults.jitter_s * jitter_draw
        d.counters.forwarded += 1
        if delay > 0.0:
            d.counters.delayed += 1
            self._send_later(data, to, now + delay)
        else:
            self.endpoint.send(data, to)

    def on_datagram(self, name: str, data: bytes, to: Address, now: float) -> None:
        """Apply direction ``name``'s faults to one datagram bound for ``to``."""
        d = self.directions[name]
        d.counters.received += 1
        lose, dup, hold, jitter = d.rng.random(4)  # always four draws: n-th datagram, n-th draws
        if lose < d.faults.loss:
            d.counters.dropped += 1
            return
        if hold < d.faults.reorder and d.held is None:
            d.counters.reordered += 1
            d.held = (data, now)
            return
        copies = 2 if dup < d.faults.duplicate else 1
        if copies == 2:
            d.counters.duplicated += 1
        for _ in range(copies):
            self._out(d, data, to, now, jitter)
        if d.held is not None:  # the held one comes after the one that overtook it
            held, d.held = d.held[0], None
            self._out(d, held, to, now, jitter)

    def _release_due(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, data, to = heapq.heappop(self._queue)
            self.endpoint.send(data, to)
        for name, d in self.directions.items():
            if d.held is not None and now - d.held[1] >= REORDER_HOLD_MAX_S:
                to = self.target if name == "forward" else self.client
                held, d.held = d.held[0], None
                if to is not None:
                    self._out(d, held, to, now, 0.0)

    def _next_wakeup(self, now: float) -> float:
        times = [now + 0.2]
        if self._queue:
            times.append(self._queue[0][0])
        times += [d.held[1] + REORDER_HOLD_MAX_S for d in self.directions.values()
                  if d.held is not None]
        return max(0.0, min(times) - now)

    # --- the loop ------------------------------------------------------------------------------
    def run(self) -> None:
        ep = self.endpoint
        while not self._stop.is_set():
            now = time.monotonic()
            self._release_due(now)
            if not wait_readable([ep], self._next_wakeup(now)):
                continue
            got = ep.recv()
            while got is not None:
                data, addr = got
                now = time.monotonic()
                if addr == self.target:
                    if self.client is not None:
                        self.on_datagram("back", data, self.client, now)
                else:
                    self.client = addr
                    self.on_datagram("forward", data, self.target, now)
                got = ep.recv()

    def start(self) -> "LossyRelay":
        self._thread = threading.Thread(target=self.run, name="lossy-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def counters(self) -> dict[str, dict[str, int]]:
        return {name: d.counters.as_dict() for name, d in self.directions.items()}


def _faults(args, name: str) -> Faults:
    def pick(kind: str) -> float:
        own = getattr(args, f"{kind}_{name}")
        return getattr(args, kind) if own is None else own
    return Faults(loss=pick("loss"), duplicate=pick("duplicate"), reorder=pick("reorder"),
                  delay_s=pick("delay_ms") / 1000.0, jitter_s=pick("jitter_ms") / 1000.0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl.relay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", type=int, default=0, metavar="PORT",
                   help="UDP port to bind (default 0: a free one, printed)")
    p.add_argument("--bind", default="127.0.0.1", help="address to bind (default loopback)")
    p.add_argument("--to", required=True, metavar="HOST:PORT", help="where to forward")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault generators")
    p.add_argument("--summary", metavar="PATH.json", help="write the counters here at exit")
    for kind, unit in (("loss", "probability"), ("duplicate", "probability"),
                       ("reorder", "probability"), ("delay_ms", "ms"), ("jitter_ms", "ms")):
        flag = kind.replace("_", "-")
        p.add_argument(f"--{flag}", type=float, default=0.0, dest=kind,
                       help=f"both directions ({unit}, default 0)")
        for name in DIRECTIONS:
            p.add_argument(f"--{flag}-{name}", type=float, default=None, dest=f"{kind}_{name}",
                           help=f"{name} direction only ({unit}; default: --{flag})")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        relay = LossyRelay(parse_address(args.to), _faults(args, "forward"),
                           _faults(args, "back"), args.seed, args.bind, args.listen)
    except (ValueError, OSError) as exc:
        print(f"relay: error: {exc}", file=sys.stderr)
        return 2

    def stop(_signum, _frame):
        relay.stop()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    host, port = relay.address
    print(f"relay: listening on udp {host}:{port} -> {relay.target[0]}:{relay.target[1]}",
          flush=True)
    relay.run()
    counters = relay.counters()
    if args.summary:
        with open(args.summary, "w") as f:
            json.dump(counters, f)
    print(f"relay: stopped: {json.dumps(counters)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
