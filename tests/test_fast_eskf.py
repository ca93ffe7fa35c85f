"""The ESKF's compiled predict step (``autopilot.estimation.eskf_kernels``) against the reference
(``Eskf._propagate``): every float equal, to the last bit (``np.array_equal`` on the bits)."""

import functools
import math

import numpy as np
import pytest

from autopilot import quaternion as qt
from autopilot.estimation import eskf as E
from autopilot.estimation.samples import ImuSample


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def assert_same(ref, fast) -> None:
    (y1, P1), (y2, P2) = ref, fast
    assert np.array_equal(bits(y1), bits(y2)), np.argwhere(bits(y1) != bits(y2))[:3].tolist()
    assert np.array_equal(bits(P1), bits(P2)), np.argwhere(bits(P1) != bits(P2))[:3].tolist()
    assert P2.flags.c_contiguous and P1.flags.c_contiguous


def random_case(rng):
    x = np.zeros(E.NX)
    x[0:6] = rng.normal(0.0, 3.0, 6)
    x[6:10] = qt.normalize(tuple(rng.normal(size=4)))
    x[10:13] = rng.normal(0.0, 0.2, 3)
    x[13:16] = rng.normal(0.0, 0.01, 3)
    x[16:20] = rng.normal(0.0, 0.05, 4)
    L = rng.normal(0.0, 0.1, (E.N, E.N)) * rng.choice([1e-6, 1e-3, 1.0], (E.N, E.N))
    P = L @ L.T
    P = 0.5 * (P + P.T)
    scale = rng.choice([1e-9, 1e-4, 1.0])
    imu = ImuSample(int(rng.integers(0, 10**9)), tuple(rng.normal(0.0, 5.0, 3) + (0, 0, -9.81)),
                    tuple(rng.normal(0.0, 2.0, 3) * scale),
                    float(rng.choice([0.002, 0.004, 0.0025])))
    return x, P, imu


def test_kernel_equals_the_reference_on_random_inputs():
    rng = np.random.default_rng(17)
    noise = E.EskfNoise()
    ref, fast = E.Eskf(noise), E.Eskf(noise, fast=True)
    for _ in range(200):
        x, P, imu = random_case(rng)
        assert_same(ref._propagate(x, P, imu), fast._propagate(x, P, imu))


def test_small_rotation_branch_and_zero_rate():
    """The Taylor branch of Exp (|ω dt/2| < 1e-8) and an exactly zero rate."""
    rng = np.random.default_rng(3)
    ref, fast = E.Eskf(), E.Eskf(fast=True)
    for rate in ((0.0, 0.0, 0.0), (1e-7, -2e-7, 3e-8), (1e-3, 0.0, 0.0)):
        x, P, imu = random_case(rng)
        x[13:16] = 0.0
        imu = ImuSample(imu.time_usec, imu.specific_force_m_s2, rate, 0.002)
        assert_same(ref._propagate(x, P, imu), fast._propagate(x, P, imu))


def test_reference_covariance_is_f_p_ft():
    """covariance_predict is F_x P F_xᵀ (to rounding), F_x built as a dense matrix."""
    rng = np.random.default_rng(5)
    x, P, imu = random_case(rng)
    dt, hdt2 = imu.dt_s, 0.5 * imu.dt_s * imu.dt_s
    q = qt.normalize(tuple(rng.normal(size=4)))
    qm = qt.normalize(tuple(rng.normal(size=4)))
    qs = qt.normalize(tuple(rng.normal(size=4)))
    u = tuple(rng.normal(size=3))
    A = np.array(qt.rotation_matrix(q)) @ E.skew(u)
    assert np.allclose(np.array(E.mat_skew(qt.rotation_matrix(q), u)), A, rtol=0, atol=1e-15)
    phi = math.exp(-dt / 60.0)
    F = np.eye(E.N)
    F[E.P_, E.V_] = dt * E.I3
    F[E.TH, E.BG] = -dt * E.I3
    F[E.BGPS, E.BGPS] = phi * E.I3
    F[E.V_, E.TH] = -dt * A
    F[E.P_, E.TH] = -hdt2 * A
    F[E.V_, E.BA] = -dt * np.array(qt.rotation_matrix(qm))
    F[E.P_, E.BA] = -hdt2 * np.array(qt.rotation_matrix(qm))
    F[E.TH, E.TH] = np.array(qt.rotation_matrix(qs)).T
    C = E.transition_coefficients(E.mat_skew(qt.rotation_matrix(q), u), qt.rotation_matrix(qm),
                                  qt.rotation_matrix(qs), dt, hdt2)
    got = E.covariance_predict(P, C, phi)
    want = F @ P @ F.T
    assert np.allclose(got, want, rtol=1e-13, atol=1e-13 * np.max(np.abs(want)))


@pytest.fixture(scope="module")
def numba():
    return pytest.importorskip("numba")


def assert_same_update(ref, fast) -> None:
    (r1, x1, P1), (r2, x2, P2) = ref, fast
    assert r1.accepted == r2.accepted
    for a, b in ((r1.test_ratio, r2.test_ratio), (r1.innovation_var, r2.innovation_var),
                 (x1, x2), (P1, P2)):
        assert np.array_equal(bits(a), bits(b)), np.argwhere(bits(a) != bits(b))[:3].tolist()


def fly_through_both(monkeypatch, name: str) -> tuple[int, int]:
    """A whole in-process flight of ``name`` (delayed fusions' replays included): every
    _propagate and _update call's inputs through the kernels too; every output equal."""
    from sitl.runner import run_inprocess
    from sitl_plant.scenario import load_scenario

    propagate, update = E.Eskf._propagate, E.Eskf._update
    kernels: dict[int, E.Eskf] = {}
    count = {"predict": 0, "update": 0, "accepted": 0}

    def fast_of(self):
        fast = kernels.get(id(self))
        if fast is None:
            fast = kernels[id(self)] = E.Eskf(self.noise, fast=True)
        return fast

    def both_propagate(self, x, P, imu):
        out = propagate(self, x, P, imu)
        assert_same(out, fast_of(self)._propagate_fast(x, P, imu))
        count["predict"] += 1
        return out

    def both_update(self, x, P, r, H, R, gate_sigma):
        out = update(x, P, r, H, R, gate_sigma)
        assert_same_update(out, fast_of(self)._update_fast(x, P, r, H, R, gate_sigma))
        count["update"] += 1
        count["accepted"] += out[0].accepted
        return out

    monkeypatch.setattr(E.Eskf, "_propagate", both_propagate)
    monkeypatch.setattr(E.Eskf, "_update", both_update)
    scenario = load_scenario(name)
    run_inprocess(scenario)
    # 500 Hz over the flight, plus the replays after each delayed measurement
    assert count["predict"] > int(scenario.duration_s * 500)
    return count["update"], count["accepted"]


def test_every_predict_and_update_of_a_seed_gps_flight(numba, monkeypatch):
    updates, accepted = fly_through_both(monkeypatch, "seed_gps")
    assert updates > 1000 and accepted > 1000


def test_every_predict_and_update_of_a_seed_mocap_flight(numba, monkeypatch):
    updates, accepted = fly_through_both(monkeypatch, "seed_mocap")
    assert updates > 1000 and accepted > 1000


def random_update_case(rng, kind: str):
    x, P, _ = random_case(rng)
    if kind == "gps":
        m = E.gps_position(x[0:3] + rng.normal(0.0, 0.5, 3), (0.5, 0.5, 0.8), 5.0)
    elif kind == "vel":
        m = E.gps_velocity(x[3:6] + rng.normal(0.0, 0.1, 3), 0.1, 5.0)
    elif kind == "baro":
        m = E.baro(100.0 - x[2] + rng.normal(0.0, 0.5), 100.0, 0.5, 5.0)
    elif kind == "mag":
        m = E.mag(tuple(rng.normal(size=3)), (0.2, 0.0, 0.4), 0.01, 5.0)
    elif kind == "mocap":
        m = E.mocap_position(x[0:3] + rng.normal(0.0, 0.01, 3), 0.01, 5.0)
    else:
        m = E.mocap_attitude(qt.normalize(tuple(rng.normal(size=4))), 0.01, 0.0)
    random_update_case.last = m
    r, H = m.model(x)
    return x, P, r, H, m.R, m.gate_sigma


@pytest.mark.parametrize("kind", ["gps", "vel", "baro", "mag", "mocap", "att"])
def test_update_kernel_equals_the_reference_on_random_inputs(numba, kind):
    """Random states and covariances, every measurement model, accepted and gated alike."""
    rng = np.random.default_rng(23)
    fast = E.Eskf(fast=True)
    seen = set()
    for _ in range(100):
        x, P, r, H, R, gate = random_update_case(rng, kind)
        ref = E.Eskf._update(x, P, r, H, R, gate)
        seen.add(ref[0].accepted)
        assert_same_update(ref, fast._update_fast(x, P, r, H, R, gate))
        assert ref[2].flags.c_contiguous and np.array_equal(ref[2], ref[2].T)


@pytest.mark.parametrize("kind", ["gps", "vel", "baro", "mag", "mocap"])
def test_a_coded_measurement_fused_in_the_kernel_is_its_models_update(numba, kind):
    """``fuse_coded`` computes the model's residual and H's entries itself (``Measurement.code``,
    ``.data``): the reference's update of ``model(x)``, innovation included, bit for bit, on
    random states, accepted and gated alike."""
    rng = np.random.default_rng(41)
    fast = E.Eskf(fast=True)
    seen = set()
    for _ in range(150):
        x, P, r, H, R, gate = random_update_case(rng, kind)
        m = random_update_case.last
        assert m.code >= 0
        for g in (gate, 0.0, 0.5):
            ref = E.Eskf._update(x, P, r, H, R, g)
            got = fast._apply(m, x, P, g)
            assert_same_update(ref, got)
            assert np.array_equal(bits(ref[0].innovation), bits(got[0].innovation))
            seen.add(ref[0].accepted)
    assert seen == {True, False}


def _buffers_equal(a: E.Eskf, b: E.Eskf) -> None:
    assert len(a.buffer) == len(b.buffer)
    for k, (s, t) in enumerate(zip(a.buffer, b.buffer)):
        assert s.time_usec == t.time_usec
        assert np.array_equal(bits(s.x), bits(t.x)), (k, np.argwhere(bits(s.x) != bits(t.x)))
        assert np.array_equal(bits(s.P), bits(t.P)), (k, np.argwhere(bits(s.P) != bits(t.P))[:3])


def test_the_compiled_replay_is_the_references_every_buffered_step(numba):
    """Delayed fusions of every coded model into the past, with corrections already at the
    replayed steps, a reset and a mocap attitude among them (the Python loop replays those),
    and a change of the IMU period: after each, every buffered x and P of the compiled filter
    is the reference's, to the last bit."""
    rng = np.random.default_rng(43)
    ref, fast = E.Eskf(), E.Eskf(fast=True)
    x, P, _ = random_case(rng)
    P = P * 1e-4 + np.eye(E.N) * 1e-4
    for f in (ref, fast):
        f.initialise(0, x, P)
    t = 0
    compiled = []   # each replay's: True when the kernel replayed it
    replay = fast._replay_compiled
    fast._replay_compiled = lambda steps: compiled.append(replay(steps)) or compiled[-1]
    for i in range(400):
        dt = 0.002 if i < 300 else 0.0025
        t += round(dt * 1e6)
        imu = ImuSample(t, tuple(rng.normal(0.0, 0.5, 3) + (0.0, 0.0, -9.81)),
                        tuple(rng.normal(0.0, 0.2, 3)), dt)
        for f in (ref, fast):
            f.predict(imu)
        if i % 7 == 3:
            back = int(rng.integers(0, 60)) * 2000
            kind = ("gps", "vel", "baro", "mag", "mocap")[i % 5]
            random_update_case(rng, kind)  # draws a model about a random state
            m = random_update_case.last
            z = fast.x  # a measurement near the estimate: accepted, mostly
            if kind in ("gps", "mocap"):
                m = (E.gps_position if kind == "gps" else E.mocap_position)(
                    z[0:3] + rng.normal(0.0, 0.05, 3), 0.5, 5.0)
            elif kind == "vel":
                m = E.gps_velocity(z[3:6] + rng.normal(0.0, 0.05, 3), 0.1, 5.0)
            elif kind == "baro":
                m = E.baro(100.0 - z[2] + z[19] + rng.normal(0.0, 0.1), 100.0, 0.5, 5.0)
            res = [f.fuse(t - back, [m]) for f in (ref, fast)]
            assert [r is None or r.accepted for r in res[0]] == \
                   [r is None or r.accepted for r in res[1]]
        if i == 150:
            for f in (ref, fast):
                f.reset_states(t - 40_000, {"p": np.zeros(3)}, {"p": np.full(3, 0.5)})
        if i == 200:
            for f in (ref, fast):
                f.fuse_one(t - 30_000, E.mocap_attitude(tuple(fast.x[6:10]), 0.05, 0.0))
        _buffers_equal(ref, fast)
    assert sum(compiled) > 30 and not all(compiled) and ref.counters == fast.counters


WARM_CHECK = """
import numpy as np
from autopilot.estimation import eskf as E, eskf_kernels as K
from autopilot.estimation.samples import ImuSample
f = E.Eskf(E.EskfNoise(), fast=True)
kernels = (K.propagate, K.update, K.fuse_coded, K.replay)
before = [len(k.signatures) for k in kernels]
x = np.zeros(E.NX)
x[9] = 1.0
f.initialise(0, x, np.eye(E.N) * 0.01)
sv = np.array([0.05, 0.05, 0.08])  # as Estimator.on_gps passes them
def every_kind():
    return (E.gps_position((0.1, 0.2, 0.3), 0.02, 5.0), E.gps_velocity((0.1, 0.0, 0.0), sv, 5.0),
            E.baro(99.0, 100.0, 0.08, 5.0), E.mag((0.2, 0.01, 0.43), np.array([0.2, 0.0, 0.43]),
                                                  0.004, 3.0),
            E.mocap_position((0.0, 0.0, 0.0), 0.01, 5.0),
            E.mocap_attitude((0.0, 0.0, 0.0, 1.0), 0.01, 0.0))
for m in every_kind():
    f.fuse_one(f.time_usec, m)
for i in range(1, 6):  # then into the past: replayed (the mocap attitude's by the Python loop)
    f.predict(ImuSample(2000 * i, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0), 0.002))
for m in every_kind()[:5]:
    f.fuse_one(f.time_usec - 6000, m)
f.fuse_one(f.time_usec - 4000, every_kind()[5])
print(" ".join(map(str, before)), " ".join(str(len(k.signatures)) for k in kernels))
"""


def test_the_fast_filter_compiles_every_update_it_will_run_when_it_is_made(numba):
    """In a fresh process (the autopilot's): after ``Eskf(fast=True)``, predicting, fusing each
    kind of measurement and replaying the buffer after a delayed one need no new
    specialisation of a kernel, so no step stalls on a compile; and ``update`` has one (every
    caller gives it writable arrays: read-only ones among the models' made five, compiled at
    about a second each)."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", WARM_CHECK], capture_output=True, text=True,
                         timeout=300, check=True)
    counts = list(map(int, out.stdout.split()))
    before, after = counts[:4], counts[4:]
    assert before[1] == 1 and min(before) >= 1 and after == before, (before, after)


def test_update_kernel_on_uneven_and_two_row_h(numba):
    """An H whose rows have different counts of entries (padded) and a 2-row H (the 2×2
    closed-form inverse), through both."""
    rng = np.random.default_rng(29)
    fast = E.Eskf(fast=True)
    for rows in ([[0, 15], [4]], [[2], [6, 7, 8]], [[1, 5, 9]]):
        x, P, _ = random_case(rng)
        H = np.zeros((len(rows), E.N))
        for i, cols in enumerate(rows):
            H[i, cols] = rng.normal(size=len(cols))
        r = rng.normal(0.0, 0.01, len(rows))
        R = np.diag(rng.uniform(0.01, 0.1, len(rows)))
        idx, coef = E.h_structure(H)
        assert idx.shape == (len(rows), max(len(c) for c in rows))
        for gate in (0.0, 3.0):
            assert_same_update(E.Eskf._update(x, P, r, H, R, gate),
                               fast._update_fast(x, P, r, H, R, gate))


def test_reference_update_is_the_joseph_form():
    """The BLAS-free update against the textbook one in numpy's linear algebra (to rounding)."""
    rng = np.random.default_rng(31)
    for kind in ("gps", "baro", "mag", "mocap", "att"):
        x, P, r, H, R, _ = random_update_case(rng, kind)
        res, y, P1 = E.Eskf._update(x, P, r, H, R, 0.0)
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        IKH = np.eye(E.N) - K @ H
        Pj = IKH @ P @ IKH.T + K @ R @ K.T
        dx = K @ r
        G = np.eye(E.N)
        G[E.TH, E.TH] = E.I3 - E.skew(0.5 * dx[E.TH])
        want = G @ Pj @ G.T
        assert np.allclose(res.innovation_var, np.diag(S), rtol=1e-12, atol=0.0)
        assert np.allclose(y, E.inject(x, dx), rtol=1e-12, atol=1e-15)
        assert np.allclose(P1, want, rtol=1e-9, atol=1e-12 * np.max(np.abs(want)))


def test_a_flight_on_the_fast_estimator_is_the_same_flight(numba, monkeypatch):
    from sitl import runner
    from sitl_plant.scenario import load_scenario

    scenario = load_scenario("seed_mocap", {"duration_s": 3.0})
    want = runner.run_inprocess(scenario).samples
    monkeypatch.setattr(runner, "make_estimator",
                        functools.partial(runner.make_estimator, fast=True))
    got = runner.run_inprocess(scenario).samples
    assert sorted(got) == sorted(want)
    for key in want:
        assert np.array_equal(np.asarray(want[key]).view(np.uint8),
                              np.asarray(got[key]).view(np.uint8)), key
