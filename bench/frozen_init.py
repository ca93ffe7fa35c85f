"""The per-step values' construction: the dataclass's ``__init__`` against ``slot_init``'s, µs.

    .venv/bin/python bench/frozen_init.py [--calls 200000] [--runs 5] [--scenario seed]

The classes ``autopilot.frozen.slot_init`` is applied to that ``sitl demo``'s flight of
``--scenario`` (the seed, or ``seed_gps`` on sensors) builds at every step. For each: how many
it builds per 2 ms step, plant and autopilot together (counted by wrapping the classes'
``__init__`` in the processes of one flight; ``PER_STEP``), and the µs one construction takes
with the ``__init__`` that ``@dataclass(frozen=True, slots=True)`` writes (the class made anew
without ``slot_init``) and with ``slot_init``'s, in a hot loop, best of ``--runs``, alternated.
Then the µs a step the pair saves, from those counts. ``host_python_ns`` (``bench/run.py``)
before and after: the figures scale with it.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from autopilot.control.attitude_smc import AttitudeSMCOutput  # noqa: E402
from autopilot.control.position_smc import PositionSMCOutput  # noqa: E402
from autopilot.control.types import (AttitudeReference, PositionSetpoint,  # noqa: E402
                                     VehicleState)
from autopilot.estimation.samples import (BaroSample, GpsSample, ImuSample,  # noqa: E402
                                          MagSample, SensorFrame)
from autopilot.targets import Target  # noqa: E402
from sitl_plant.dynamics import PlantState  # noqa: E402

PER_STEP = {
    "seed": {PlantState: 2.0, PositionSetpoint: 1.3, VehicleState: 1.0, AttitudeSMCOutput: 1.0,
             PositionSMCOutput: 0.2, AttitudeReference: 0.2, Target: 0.2},
    "seed_gps": {PlantState: 2.0, VehicleState: 2.05, SensorFrame: 2.05, ImuSample: 2.05,
                 PositionSetpoint: 1.34, AttitudeSMCOutput: 1.0, MagSample: 0.45,
                 AttitudeReference: 0.4, BaroSample: 0.25, PositionSMCOutput: 0.2, Target: 0.2,
                 GpsSample: 0.06},
}
"""Constructions per 2 ms step of ``sitl demo`` (the reference path), plant and autopilot
together. The seed: the plant's two physics substeps; the autopilot's decoded state, its
commander's setpoint (and the ground station's targets at 50 Hz), the attitude stage's output;
the position stage's at 100 Hz. On sensors also each step's sensor frame and IMU sample, built
by the plant and again by the autopilot's decoder, the estimate as a VehicleState, and the
magnetometer, barometer and GPS samples at their rates."""


def _plain(cls):
    """``cls`` as ``@dataclass(frozen=True, slots=True)`` alone makes it."""
    fields = dataclasses.fields(cls)
    namespace = {f.name: f.default for f in fields if f.default is not dataclasses.MISSING}
    namespace["__annotations__"] = {f.name: f.type for f in fields}
    return dataclasses.dataclass(frozen=True, slots=True)(type(cls.__name__, (), namespace))


def _arguments(cls) -> tuple:
    return tuple((0.1, 0.2, 0.3) if f.default is dataclasses.MISSING or isinstance(
        f.default, tuple) else f.default for f in dataclasses.fields(cls))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=200_000)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--scenario", choices=sorted(PER_STEP), default="seed",
                    help="whose counts per step (default: the seed)")
    args = ap.parse_args()
    import run  # bench/run.py's host gauge
    print(f"host_python_ns {run.host_python_ns():.1f}")
    saved = 0.0
    print(f"{'class':<20} {'per step':>8} {'dataclass µs':>13} {'slot_init µs':>13}")
    for cls, per_step in PER_STEP[args.scenario].items():
        plain, values = _plain(cls), _arguments(cls)
        best = {plain: float("inf"), cls: float("inf")}
        for _ in range(args.runs):
            for make in (plain, cls):
                t = timeit.timeit(lambda: make(*values), number=args.calls)
                best[make] = min(best[make], t / args.calls * 1e6)
        saved += per_step * (best[plain] - best[cls])
        print(f"{cls.__name__:<20} {per_step:>8.2f} {best[plain]:>13.3f} {best[cls]:>13.3f}")
    print(f"saved per 2 ms step of the pair: {saved:.2f} µs")
    print(f"host_python_ns {run.host_python_ns():.1f}")


if __name__ == "__main__":
    main()
