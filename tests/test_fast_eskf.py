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
                    tuple(rng.normal(0.0, 2.0, 3) * scale), float(rng.choice([0.002, 0.004, 0.0025])))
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


def test_every_predict_of_a_seed_gps_flight(numba, monkeypatch):
    """A whole in-process seed_gps flight (GPS fusion replays included): every _propagate call's
    inputs through the kernel too; every x and P equal."""
    from sitl.runner import run_inprocess
    from sitl_plant.scenario import load_scenario

    reference = E.Eskf._propagate
    kernels: dict[int, E.Eskf] = {}
    count = [0]

    def both(self, x, P, imu):
        out = reference(self, x, P, imu)
        fast = kernels.get(id(self))
        if fast is None:
            fast = kernels[id(self)] = E.Eskf(self.noise, fast=True)
        assert_same(out, fast._propagate_fast(x, P, imu))
        count[0] += 1
        return out

    monkeypatch.setattr(E.Eskf, "_propagate", both)
    scenario = load_scenario("seed_gps")
    run_inprocess(scenario)
    # 500 Hz over the flight, plus the replays after each delayed fix
    assert count[0] > int(scenario.duration_s * 500)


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
