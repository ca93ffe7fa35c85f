"""µs per ESKF update, its measurement model included (issue 17): the BLAS/LAPACK update main
had (a copy, ``blas_update``) against the BLAS-free reference (``Eskf._update``) and its kernel
(``Eskf._update_fast``), on every update of an in-process flight (recorded inputs), the three
timed in alternation (best of the rounds).

    python bench/eskf_update.py [--scenario seed_gps] [--rounds 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopilot.estimation import eskf as E


def main_inject(x, dx):
    """eskf.inject as it was with the BLAS update."""
    y = x.copy()
    y[0:6] += dx[0:6]
    q = E.qt.multiply(tuple(x[E.X_Q]), E.qt.from_rotation_vector(tuple(dx[E.TH])))
    y[E.X_Q] = E.qt.normalize(q)
    y[10:20] += dx[9:19]
    return y


def blas_update(x, P, r, H, R, gate_sigma):
    """Eskf._update as it was before the BLAS-free update (numpy matmul, np.linalg.solve)."""
    PHt = P @ H.T
    S = H @ PHt + R
    s_diag = np.diag(S).copy()
    if gate_sigma > 0.0:
        ratio = r * r / (gate_sigma * gate_sigma * s_diag)
    else:
        ratio = np.zeros_like(r)
    if gate_sigma > 0.0 and float(np.max(ratio)) > 1.0:
        return E.UpdateResult(False, ratio, r, s_diag), x, P
    K = np.linalg.solve(S, PHt.T).T
    dx = K @ r
    IKH = np.eye(E.N) - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    x = main_inject(x, dx)
    G = np.eye(E.N)
    G[E.TH, E.TH] = E.I3 - E.skew(0.5 * dx[E.TH])
    P = G @ P @ G.T
    return E.UpdateResult(True, ratio, r, s_diag), x, 0.5 * (P + P.T)


def record(name: str) -> list:
    """Every update of a flight of scenario ``name``: (x, P, measurement, gate) (the replays'
    re-applied corrections with gate 0)."""
    from sitl.runner import run_inprocess
    from sitl_plant.scenario import load_scenario
    calls = []
    model_of = {}
    reference = E.Eskf._update

    def spy(x, P, r, H, R, gate_sigma):
        calls.append((x.copy(), P.copy(), model_of[id(H)], R, float(gate_sigma)))
        return reference(x, P, r, H, R, gate_sigma)

    measurement = E.Measurement.__init__

    def wrap(self, kind, model, R, gate_sigma):
        def spied(x):
            r, H = model(x)
            model_of[id(H)] = model
            return r, H
        measurement(self, kind, spied, R, gate_sigma)

    E.Eskf._update = staticmethod(spy)
    E.Measurement.__init__ = wrap
    # the models give their H's entries when they make H (at its first use in a flight): keep
    # them all, as if each H were made just before its first timed update
    E.STRUCTURES_MAX = 1 << 30
    try:
        run_inprocess(load_scenario(name))
    finally:
        E.Eskf._update = staticmethod(reference)
        E.Measurement.__init__ = measurement
    return calls


def timed(update, calls) -> float:
    """µs per (model + update) over the recorded calls."""
    t0 = time.perf_counter()
    for x, P, model, R, gate in calls:
        r, H = model(x)
        update(x, P, r, H, R, gate)
    return (time.perf_counter() - t0) / len(calls) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="seed_gps")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    calls = record(args.scenario)
    fast = E.Eskf(fast=True)
    paths = {"blas": blas_update, "reference": E.Eskf._update, "kernel": fast._update_fast}
    best = {k: float("inf") for k in paths}
    for _ in range(args.rounds):
        for key, fn in paths.items():
            best[key] = min(best[key], timed(fn, calls))
    print(f"{args.scenario}: {len(calls)} updates, best of {args.rounds} rounds, "
          "µs per model + update:")
    for key, us in best.items():
        print(f"  {key:10s} {us:7.2f}")


if __name__ == "__main__":
    main()
