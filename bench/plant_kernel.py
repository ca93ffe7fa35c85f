"""The plant's physics step: reference vs compiled kernel (issue 17), µs per step.

    .venv/bin/python bench/plant_kernel.py [--scenario seed] [--steps 10000] [--cold]

Prints, for the scenario's plant under the rotor commands of its own in-process flight (the
first ``--steps`` physics steps): the reference ``Plant.step`` and ``Plant.advance`` (two steps
held, as ``sitl-plant`` steps them: one PlantState, after the second); ``FastPlant.step`` (the
drop-in, a PlantState built per step); ``FastPlant.advance`` (two steps held, as ``sitl-plant
--fast`` steps it: the state built on read only); ``plant_step`` called from Python on the
arrays; and the compiled
loop ``plant_run`` over the same commands (what a compiled flight loop pays per step). Each the
best of 5. ``--cold`` first deletes this module's numba cache (``sitl_plant/__pycache__/
dynamics_kernels.*.nbi/.nbc``) and reports the first call's compile time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="seed")
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--cold", action="store_true")
    args = ap.parse_args()
    if args.cold:
        cache = Path(__file__).resolve().parent.parent / "sitl_plant" / "__pycache__"
        for f in list(cache.glob("dynamics_kernels.*.nbi")) + list(cache.glob(
                "dynamics_kernels.*.nbc")):
            f.unlink()
    t = time.perf_counter()
    import sitl.runner
    from sitl_plant import dynamics_kernels as K
    from sitl_plant.plant import make_plant
    from sitl_plant.scenario import load_scenario
    print(f"imports: {time.perf_counter() - t:.2f} s")
    scenario = load_scenario(args.scenario)
    params, state = K.plant_arrays(make_plant(scenario))
    t = time.perf_counter()
    K.plant_step(state, params, 0.0, 0.0, 0.0, 0.0)
    first = time.perf_counter() - t
    t = time.perf_counter()
    K.plant_run(state, params, np.zeros((1, 4)), 1)
    first_loop = time.perf_counter() - t
    print(f"first call of plant_step ({'compile, cold cache' if args.cold else 'cache load'}):"
          f" {first:.2f} s; of plant_run: {first_loop:.2f} s")

    commands = []
    real = sitl.runner.make_plant

    class Recorder:
        def __init__(self, plant):
            self.plant = plant

        def __getattr__(self, name):
            return getattr(self.plant, name)

        def step(self, command):
            commands.append(tuple(command))
            return self.plant.step(command)

        def advance(self, command, steps):  # the runner's call: each step recorded
            for _ in range(steps):
                st = self.step(command)
            return st
    sitl.runner.make_plant = lambda sc: Recorder(real(sc))
    sitl.runner.run_inprocess(scenario)
    sitl.runner.make_plant = real
    commands = commands[:args.steps]
    n = len(commands)
    array = np.asarray(commands, dtype=np.float64)

    def best(run) -> float:
        times = []
        for _ in range(5):
            t = time.perf_counter()
            run()
            times.append(time.perf_counter() - t)
        return min(times) / n * 1e6

    def reference():
        p = make_plant(scenario)
        for c in commands:
            p.step(c)

    def fast_plant():
        p = K.FastPlant(make_plant(scenario))
        for c in commands:
            p.step(c)

    pairs = commands[::2]

    def reference_advance():
        p = make_plant(scenario)
        for c in pairs:
            p.advance(c, 2)

    def fast_advance():
        p = K.FastPlant(make_plant(scenario))
        for c in pairs:
            p.advance(c, 2)

    def kernel():
        pr, st = K.plant_arrays(make_plant(scenario))
        step = K.plant_step
        for c0, c1, c2, c3 in commands:
            step(st, pr, c0, c1, c2, c3)

    def loop():
        pr, st = K.plant_arrays(make_plant(scenario))
        K.plant_run(st, pr, array, 1)
    print(f"{args.scenario}, {n} physics steps, µs per step (best of 5):")
    for name, run in (("reference Plant.step", reference),
                      ("reference Plant.advance(c, 2)", reference_advance),
                      ("FastPlant.step", fast_plant),
                      ("FastPlant.advance(c, 2)", fast_advance),
                      ("plant_step from Python", kernel), ("plant_run (compiled loop)", loop)):
        print(f"  {name:30s} {best(run):8.3f}")


if __name__ == "__main__":
    main()
