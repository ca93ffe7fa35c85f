"""The onboard estimator (``autopilot.estimation``): the ESKF, its wrapper and the gyro low-pass,
on simulated sensors.

The truth is a rigid body on a smooth known path (position and Euler angles analytic in time,
optionally static first for a ground alignment); the sensors are generated here with the plant's
sensor definitions (a stand-in for ``sitl_plant/sensors.py``): at 500 Hz the IMU sample at t_k
covers (t_{k-1}, t_k] with gyro = Log(q_{k-1}⁻¹ q_k)/dt and accel = R(q_mid)ᵀ(Δv/dt − g e3),
q_mid = q_{k-1} ⊗ Exp(½Δθ), plus turn-on bias, bias random walk (Gauss–Markov) and white noise;
mag 100 Hz, baro 50 Hz, GPS 5 Hz (Gauss–Markov position error, delivered 0.12 s late, stamped
with the delivery time), mocap 100 Hz (stamped with the capture time, delivered 4 ms later).
Seeded numpy noise.

Consistency (NEES): for each of N seeds, the NEES of the position (3 dof) and of the attitude
error (3 dof) is averaged over the run (after a short start-up transient); the mean over the N
runs of these time averages is compared with the 95 % bounds of chi2(3N)/N. This treats each
run's time average as one chi2(3) draw, which ignores the variance reduction of averaging over
a run (so the bounds are wider than exact ones; they are conservative), but it is valid however
long the errors stay correlated (the GPS error's 60 s correlation time is longer than a run).
With mocap, whose errors decorrelate within a second, the NEES is also sampled at 1 s instants
and checked against the tighter chi2(3M)/M bounds of the M samples. Each NEES check is shown to
be able to fail: the GPS one fails for a filter without the GPS error state.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from autopilot import jit
from autopilot import quaternion as qt
from autopilot.control.types import VehicleState
from autopilot.estimation import eskf as E
from autopilot.estimation.estimator import (ATTITUDE, CONST_POS_MODE, GPS_GLITCH, POS_HORIZ_ABS,
                                            POS_HORIZ_REL, Estimator, EstimatorConfig)
from autopilot.estimation.filters import LowPassFilter2p
from autopilot.estimation.samples import (BaroSample, GpsSample, ImuSample, MagSample,
                                          MocapSample, SensorFrame)

G = 9.81
HZ = 500
DT = 1.0 / HZ
DT_US = 2000
HOME_ALT = 488.0
GPS_DELAY_TICKS = 60        # 0.12 s
MOCAP_DELAY_TICKS = 2       # 4 ms
N_SEEDS = 5

IMU = dict(gyro_nd=1.8665e-4, gyro_rw=3.8785e-5, gyro_tau=1000.0, gyro_on=0.0087,
           acc_nd=1.86e-3, acc_rw=6.0e-3, acc_tau=300.0, acc_on=0.196)


def field_ned():
    d, i = math.radians(3.0), math.radians(63.5)
    return 0.482 * np.array([math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), math.sin(i)])


# ---- truth -------------------------------------------------------------------------------------
def warp(t, t_static):
    """Time along the path: frozen (static) until t_static, then a smooth start:
    τ = s − T(1 − e^{−s/T}), τ' = 1 − e^{−s/T} (velocity continuous, from rest)."""
    s = np.maximum(t - t_static, 0.0)
    T = 1.0
    return s - T * (1.0 - np.exp(-s / T)), 1.0 - np.exp(-s / T)


def path(t, t_static=0.0, euler0=(0.2, 0.15, 0.0)):
    """Position, velocity (NED) and Euler angles (roll, pitch, yaw) at times t (n,)."""
    tau, dtau = warp(t, t_static) if t_static > 0.0 else (t, np.ones_like(t))
    w = math.pi / 5.0
    p = np.c_[2.5 * np.sin(w * tau), 1.5 * np.sin(2 * w * tau), -1.0 - 0.5 * np.sin(0.5 * w * tau)]
    v = np.c_[2.5 * w * np.cos(w * tau), 3.0 * w * np.cos(2 * w * tau),
              -0.25 * w * np.cos(0.5 * w * tau)] * dtau[:, None]
    r0, p0, y0 = euler0
    eul = np.c_[r0 + 0.2 * np.sin(0.9 * tau), p0 + 0.15 * np.sin(0.7 * tau),
                y0 + 0.5 * np.sin(0.2 * tau) + 0.1 * tau]
    return p, v, eul


class Flight:
    """Truth and sensor streams over ``duration_s`` at 500 Hz (tick k at t = k·2 ms)."""

    def __init__(self, seed, duration_s, t_static=0.0, euler0=(0.2, 0.15, 0.0)):
        rng = np.random.default_rng(seed)
        n = int(round(duration_s * HZ)) + 1
        self.n = n
        self.t = np.arange(n) * DT
        self.p, self.v, eul = path(self.t, t_static, euler0)
        self.rot = Rotation.from_euler("ZYX", eul[:, ::-1])      # R = Rz(yaw) Ry(pitch) Rx(roll)
        self.q = self.rot.as_quat()                               # scalar-last, body -> NED
        # IMU: index k (1..n-1) covers (t_{k-1}, t_k]
        d_rot = self.rot[:-1].inv() * self.rot[1:]
        dth = d_rot.as_rotvec()
        q_mid = self.rot[:-1] * Rotation.from_rotvec(0.5 * dth)
        f_true = q_mid.inv().apply((self.v[1:] - self.v[:-1]) / DT - G * np.array([0, 0, 1.0]))

        def bias(on, rw, tau):
            phi = math.exp(-DT / tau)
            walk = lfilter([1.0], [1.0, -phi], rw * math.sqrt(DT) * rng.standard_normal((n - 1, 3)),
                           axis=0)
            return on * rng.standard_normal(3) + walk

        self.rate = dth / DT                                      # true mean body rate
        self.gyro_bias = bias(IMU["gyro_on"], IMU["gyro_rw"], IMU["gyro_tau"])
        self.accel_bias = bias(IMU["acc_on"], IMU["acc_rw"], IMU["acc_tau"])
        self.gyro = dth / DT + self.gyro_bias + IMU["gyro_nd"] * math.sqrt(HZ) * \
            rng.standard_normal((n - 1, 3))
        self.accel = f_true + self.accel_bias + IMU["acc_nd"] * math.sqrt(HZ) * \
            rng.standard_normal((n - 1, 3))
        # mag 100 Hz, baro 50 Hz
        self.mag = self.rot.inv().apply(field_ned()) + 4e-4 * math.sqrt(100.0) * \
            rng.standard_normal((n, 3))
        self.baro = HOME_ALT - self.p[:, 2] + 0.0832 * rng.standard_normal(n)
        # GPS 5 Hz: Gauss–Markov error sampled at the fix times, started stationary
        m = n // 100 + 1
        phi = math.exp(-0.2 / 60.0)
        sig = np.array([0.02, 0.02, 0.035])
        drive = sig * math.sqrt(1.0 - phi * phi) * rng.standard_normal((m, 3))
        drive[0] = sig * rng.standard_normal(3)
        self.gps_err = lfilter([1.0], [1.0, -phi], drive, axis=0)
        self.gps_vel_err = np.array([0.05, 0.05, 0.08]) * rng.standard_normal((m, 3))
        # mocap 100 Hz
        self.mocap_pos_err = 5e-4 * rng.standard_normal((n, 3))
        self.mocap_q = (self.rot * Rotation.from_rotvec(1e-3 * rng.standard_normal((n, 3)))
                        ).as_quat()

    def state(self, k) -> VehicleState:
        return VehicleState(tuple(self.p[k]), tuple(self.v[k]), tuple(self.q[k]),
                            tuple(self.gyro[k - 1] if k else self.gyro[0]))

    def frame(self, k, sensors, gps_drop=(), mocap_drop=(), gps_glitch=None) -> SensorFrame:
        t_us = k * DT_US
        imu = ImuSample(t_us, tuple(self.accel[k - 1]), tuple(self.gyro[k - 1]), DT)
        mag = baro = gps = mocap = None
        if "mag" in sensors and k % 5 == 0:
            mag = MagSample(t_us, tuple(self.mag[k]))
        if "baro" in sensors and k % 10 == 0:
            baro = BaroSample(t_us, 0.0, float(self.baro[k]), 15.0)
        km = k - GPS_DELAY_TICKS
        if "gps" in sensors and km >= 0 and km % 100 == 0 and not in_window(k * DT, gps_drop):
            pos = self.p[km] + self.gps_err[km // 100]
            if gps_glitch is not None and abs(k * DT - gps_glitch) < 1e-9:
                pos = pos + np.array([10.0, 0.0, 0.0])
            gps = GpsSample(t_us, tuple(pos), tuple(self.v[km] + self.gps_vel_err[km // 100]),
                            0.02, 0.035)
        kc = k - MOCAP_DELAY_TICKS
        if "mocap" in sensors and kc >= 0 and kc % 5 == 0 and not in_window(kc * DT, mocap_drop):
            mocap = MocapSample(kc * DT_US, tuple(self.p[kc] + self.mocap_pos_err[kc]),
                                tuple(self.mocap_q[kc]), 5e-4, 1e-3)
        return SensorFrame(imu, mag, baro, gps, mocap)


def in_window(t, windows):
    return any(a <= t < b for a, b in windows)


def config_for(sensors, **overrides) -> EstimatorConfig:
    tables = {name: {} for name in ("imu", *sensors)}
    return EstimatorConfig.from_tables(tables, overrides)


class Run:
    """An estimator flown over a Flight; errors and covariances recorded every 10 ms."""

    def __init__(self, flight: Flight, sensors, known_start=True, seed=0, record_from_s=0.0,
                 gps_drop=(), mocap_drop=(), gps_glitch=None, **overrides):
        # the compiled predict where numba is installed: the same floats (test_fast_eskf.py)
        self.est = est = Estimator(config_for(sensors, **overrides), HZ, fast=jit.AVAILABLE)
        if known_start:
            est.start_known(0, flight.state(0), seed)
        self.rows = []          # (t, e_p, e_th, P_pp, P_thth)
        self.rate_err = []      # body rate the controller sees − the true mean rate
        self.events = []        # (t, severity, text)
        self.status = []        # (t, status)
        for k in range(1, flight.n):
            frame = flight.frame(k, sensors, gps_drop, mocap_drop, gps_glitch)
            est.on_frame(frame)
            est.check_timeouts(k * DT_US)
            self.events += [(k * DT, *e) for e in est.events()]
            if est.aligned and (k % 25 == 0 or frame.gps is not None):
                self.status.append((k * DT, est.status()))
            if k % 5 == 0 and est.aligned:
                if k * DT >= record_from_s:
                    self.rate_err.append(np.subtract(est.vehicle_state().body_rate_rad_s,
                                                     flight.rate[k - 1]))
                    f = est.filter
                    e_p = flight.p[k] - f.position
                    e_th = qt.to_rotation_vector(qt.multiply(qt.conjugate(f.attitude),
                                                             tuple(flight.q[k])))
                    self.rows.append((k * DT, e_p, np.array(e_th), f.position_covariance(),
                                      f.attitude_covariance()))
        self.t = np.array([r[0] for r in self.rows])
        self.e_p = np.array([r[1] for r in self.rows])
        self.e_th = np.array([r[2] for r in self.rows])

    def nees(self, which):
        i = 1 if which == "p" else 2
        return np.array([r[i] @ np.linalg.solve(r[i + 2], r[i]) for r in self.rows])

    def rms(self, which, axes=slice(None)):
        e = self.e_p if which == "p" else self.e_th
        return float(np.sqrt(np.mean(np.sum(e[:, axes] ** 2, axis=1))))


def nees_check(runs, label):
    """Mean over runs of each run's time-averaged NEES, against chi2(3N)/N 95 % bounds."""
    n = len(runs)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    out = {}
    for which in ("p", "th"):
        per_run = [float(np.mean(r.nees(which))) for r in runs]
        mean = float(np.mean(per_run))
        print(f"{label}: NEES {which} per run {np.round(per_run, 2)}, mean {mean:.2f}, "
              f"95% bounds [{lo:.2f}, {hi:.2f}]")
        out[which] = (mean, lo, hi)
    return out


# ---- the gyro low-pass ---------------------------------------------------------------------------
def test_lowpass_dc_gain_one_and_minus_3db_at_cutoff():
    fs, fc = 500.0, 40.0
    lpf = LowPassFilter2p(fs, fc)
    out = [lpf.apply((1.0, -2.0, 0.5)) for _ in range(500)]
    assert np.allclose(out[-1], (1.0, -2.0, 0.5), atol=1e-9)
    for f_hz, want_db in ((fc, -3.01), (5.0, 0.0)):
        lpf = LowPassFilter2p(fs, fc)
        t = np.arange(4000) / fs
        y = np.array([lpf.apply((math.sin(2 * math.pi * f_hz * ti), 0.0, 0.0))[0] for ti in t])
        amp = np.sqrt(2.0 * np.mean(y[2000:] ** 2))
        assert 20 * math.log10(amp) == pytest.approx(want_db, abs=0.05)
    # PX4's coefficients at 500 / 40 Hz, and the disabled filter passes the input through
    assert lpf.b0 == pytest.approx(0.046131802093312926, rel=1e-12)
    assert lpf.a1 == pytest.approx(-1.3072850288493234, rel=1e-12)
    assert lpf.reset((3.0, 2.0, 1.0)) == pytest.approx((3.0, 2.0, 1.0))
    for cutoff in (0.0, 250.0, 300.0):
        off = LowPassFilter2p(fs, cutoff)
        assert not off.enabled and off.apply((1.5, 2.5, 3.5)) == (1.5, 2.5, 3.5)


# ---- configuration -------------------------------------------------------------------------------
def test_config_from_tables():
    c = EstimatorConfig.from_tables(
        {"imu": {"gyro_noise_density_rad_s_rthz": 1e-3, "seed": 3},
         "gps": {"delay_s": 0.2, "horizontal_sigma_m": 0.5, "outages_s": [[1, 2]]},
         "mag": {"declination_deg": 10.0, "rate_hz": 50.0},
         "mocap": {"enabled": False, "position_sigma_m": 0.01}},
        {"mag_gate": 4.0, "gps_delay_s": 0.15})
    assert c.gyro_noise_density_rad_s_rthz == 1e-3 and c.gps_horizontal_sigma_m == 0.5
    assert c.gps_delay_s == 0.15                      # [estimator] overrides [sensors]
    assert c.declination_deg == 10.0 and c.mag_rate_hz == 50.0 and c.mag_gate == 4.0
    assert (c.has_imu, c.has_gps, c.has_mag, c.has_baro, c.has_mocap) == (True, True, True,
                                                                          False, False)
    assert c.accel_noise_density_m_s2_rthz == 1.86e-3  # default
    with pytest.raises(ValueError):
        EstimatorConfig.from_tables({}, {"no_such_key": 1})


# ---- alignment ---------------------------------------------------------------------------------
@pytest.mark.parametrize("euler_deg", [(10.0, -5.0, 120.0), (-20.0, 15.0, -60.0)])
def test_ground_alignment_from_a_static_tilted_pose(euler_deg):
    roll, pitch, yaw = (math.radians(a) for a in euler_deg)
    fl = Flight(1, 1.6, t_static=100.0, euler0=(roll, pitch, yaw))
    est = Estimator(config_for(("gps", "baro", "mag")), HZ)
    assert est.why_not_ready() == "Preflight Fail: ekf2 not aligned"
    for k in range(1, fl.n):
        est.on_frame(fl.frame(k, ("gps", "baro", "mag")))
        if est.aligned:
            break
    assert est.aligned and (6, "EKF aligned") in est.events()
    r, p, y = qt.to_euler_zyx(est.vehicle_state().attitude)
    dyaw = math.remainder(y - yaw, 2 * math.pi)
    print(f"alignment at {euler_deg} deg: errors roll {math.degrees(r - roll):+.2f}, pitch "
          f"{math.degrees(p - pitch):+.2f}, yaw {math.degrees(dyaw):+.2f} deg")
    # tilt: to the accel bias (0.196 m/s² turn-on σ ~ 1.1°); yaw: to a few degrees
    assert math.degrees(abs(r - roll)) < 3.0 and math.degrees(abs(p - pitch)) < 3.0
    assert math.degrees(abs(math.remainder(y - yaw, 2 * math.pi))) < 3.0
    # the sign conventions by themselves: f = −g Rᵀ e3 with no noise gives the exact angles
    f = -G * np.array(qt.rotate_inverse(qt.from_euler_zyx(roll, pitch, yaw), (0.0, 0.0, 1.0)))
    assert math.atan2(-f[1], -f[2]) == pytest.approx(roll)
    assert math.atan2(f[0], math.hypot(f[1], f[2])) == pytest.approx(pitch)


def test_ground_alignment_without_mag_takes_yaw_from_mocap():
    yaw = 2.1
    fl = Flight(3, 2.0, t_static=100.0, euler0=(0.1, -0.05, yaw))
    est = Estimator(config_for(("mocap",)), HZ)
    k = 1
    while not est.aligned:
        est.on_frame(fl.frame(k, ("mocap",)))
        k += 1
    # aligned with yaw 0 and a large σ: not ready yet
    assert abs(qt.to_euler_zyx(est.vehicle_state().attitude)[2]) < 0.1
    assert est.why_not_ready() == "Preflight Fail: attitude estimate not converged"
    for k in range(k, k + 100):
        est.on_frame(fl.frame(k, ("mocap",)))
    assert qt.angle_between(est.vehicle_state().attitude, tuple(fl.q[k])) < math.radians(0.3)
    assert est.converged and np.linalg.norm(est.filter.position - fl.p[k]) < 2e-3


def test_alignment_restarts_on_motion():
    fl = Flight(2, 3.0, t_static=0.5)          # moves from 0.5 s
    est = Estimator(config_for(("gps", "baro", "mag")), HZ)
    for k in range(1, fl.n):
        est.on_frame(fl.frame(k, ("gps", "baro", "mag")))
    assert not est.aligned and est.align_restarts >= 1


# ---- flights -------------------------------------------------------------------------------------
def test_mocap_flight_position_and_attitude():
    fl = Flight(10, 20.0)
    run = Run(fl, ("mocap",), seed=10, record_from_s=1.0)
    rms_p, rms_th = run.rms("p"), run.rms("th")
    per_axis = np.sqrt(np.mean(run.e_p ** 2, axis=0))
    sigma = np.sqrt(np.mean([np.trace(r[3]) for r in run.rows]))
    print(f"mocap+IMU 20 s: position RMS {rms_p * 1e3:.3f} mm (3D; per axis "
          f"{np.round(per_axis * 1e3, 3)} mm; the filter's own 3D 1σ {sigma * 1e3:.3f} mm; "
          f"mocap noise 0.5 mm per axis), attitude RMS {math.degrees(rms_th):.4f} deg "
          f"({rms_th * 1e3:.3f} mrad)")
    assert rms_p < 0.5e-3 and np.all(per_axis < 0.25e-3)
    rate_rms = float(np.sqrt(np.mean(np.sum(np.square(run.rate_err), axis=1))))
    raw_rms = 8.7266e-4 * math.sqrt(HZ) * math.sqrt(3.0)
    print(f"  body rate (40 Hz low-pass of gyro − b̂_g) RMS error {rate_rms:.4f} rad/s "
          f"(raw gyro white noise {raw_rms:.4f} rad/s)")
    assert rate_rms < 0.6 * raw_rms
    assert rms_th < 1.0e-3
    st = run.est.status()
    assert run.est.converged and st.mocap_ok and st.flags & POS_HORIZ_REL
    assert not st.flags & POS_HORIZ_ABS                      # mocap is a local position


def test_gps_flight_from_ground_alignment():
    fl = Flight(11, 30.0, t_static=3.0, euler0=(0.05, -0.03, 0.8))
    sensors = ("gps", "baro", "mag")
    run = Run(fl, sensors, known_start=False, record_from_s=8.0)
    est = run.est
    assert any(text == "EKF aligned" for _, _, text in run.events)
    gps_err = np.sqrt(np.mean(np.sum(fl.gps_err ** 2, axis=1)))
    rms_p = run.rms("p")
    yaw_err = np.degrees(np.abs(run.e_th @ np.array([0, 0, 1.0])))   # ≈ yaw for small tilt
    print(f"GPS+baro+mag 30 s from alignment: position RMS {rms_p:.4f} m (GPS error RMS "
          f"{gps_err:.4f} m), attitude RMS {math.degrees(run.rms('th')):.3f} deg, "
          f"max |yaw err| {yaw_err.max():.2f} deg")
    assert rms_p < 2.5 * gps_err + 0.02
    assert yaw_err.max() < 3.0
    ready = [t for t, s in run.status if s.converged]
    # aligned within 6 s; ready to arm once the GPS has also been healthy for gps_check_s (10 s,
    # EKF2's GPS checks)
    aligned = [t for t, s in run.status if s.aligned]
    assert aligned and aligned[0] < 6.0, aligned[:1]
    assert ready and 10.0 <= ready[0] < 12.0, ready[:1]
    st = est.status()
    assert st.converged and st.gps_ok and st.baro_ok and st.mag_ok and st.position_valid
    assert st.flags & ATTITUDE and st.flags & POS_HORIZ_ABS and not st.flags & CONST_POS_MODE
    assert st.pos_horiz_accuracy_m < 0.1 and est.why_not_ready() is None


def test_nees_consistency_mocap():
    runs = [Run(Flight(100 + s, 12.0), ("mocap",), seed=s, record_from_s=1.0)
            for s in range(N_SEEDS)]
    for which, (mean, lo, hi) in nees_check(runs, "mocap").items():
        assert lo < mean < hi, (which, mean, lo, hi)
    # with mocap the errors decorrelate within a second: the NEES sampled at 1 s intervals
    # (11 instants a run, 55 in all) against the tighter chi2(3·55)/55 bounds
    for which in ("p", "th"):
        samples = np.concatenate([r.nees(which)[np.searchsorted(r.t, np.arange(1.0, 12.0))]
                                  for r in runs])
        lo, hi = chi2.ppf([0.025, 0.975], 3 * len(samples)) / len(samples)
        print(f"mocap: NEES {which} at 1 s instants, mean of {len(samples)}: "
              f"{samples.mean():.2f}, 95% bounds [{lo:.2f}, {hi:.2f}]")
        assert lo < samples.mean() < hi, (which, samples.mean(), lo, hi)


def test_nees_consistency_gps():
    flights = [Flight(200 + s, 15.0) for s in range(N_SEEDS)]
    runs = [Run(fl, ("gps", "baro", "mag"), seed=s, record_from_s=2.0)
            for s, fl in enumerate(flights)]
    for which, (mean, lo, hi) in nees_check(runs, "gps").items():
        assert lo < mean < hi, (which, mean, lo, hi)
    # the check can fail: without the GPS error state (its σ ~ 0, the fixes' error taken as
    # white, 0.03 m) the filter is overconfident with the 60 s-correlated error
    white = [Run(fl, ("gps", "baro", "mag"), seed=s, record_from_s=2.0,
                 gps_horizontal_sigma_m=1e-4, gps_vertical_sigma_m=1e-4,
                 gps_position_white_sigma_m=0.03) for s, fl in enumerate(flights[:3])]
    mean, lo, hi = nees_check(white, "gps, no GPS error state")["p"]
    assert mean > hi


def test_delayed_gps_buffer_matters():
    """Fused at its measurement time (gps_delay_s = 0.12) the delayed fix keeps the filter
    consistent; fused as if current (gps_delay_s = 0) it is measurably worse: with the gates
    most fixes are rejected and the estimate dead-reckons; without gates it follows a fix
    0.12 s old and its NEES shows it."""
    results = {}
    cases = {"buffered (delay 0.12 s)": dict(gps_delay_s=0.12),
             "as if current, gated": dict(gps_delay_s=0.0),
             "as if current, no gates": dict(gps_delay_s=0.0, gps_pos_gate=0.0, gps_vel_gate=0.0)}
    for name, overrides in cases.items():
        runs = [Run(Flight(300 + s, 12.0), ("gps", "baro", "mag"), seed=s, record_from_s=2.0,
                    **overrides) for s in range(3)]
        rms = float(np.mean([r.rms("p") for r in runs]))
        nees = float(np.mean([np.mean(r.nees("p")) for r in runs]))
        rejected = sum(r.est.filter.counters.get("rejected_gps_pos", 0) for r in runs)
        results[name] = (rms, nees)
        print(f"GPS {name}: position RMS {rms:.4f} m, mean NEES p {nees:.2f}, "
              f"GPS positions rejected {rejected} (of {3 * 60})")
    lo, hi = chi2.ppf([0.025, 0.975], 9) / 3
    good = results["buffered (delay 0.12 s)"]
    assert lo < good[1] < hi
    for name in ("as if current, gated", "as if current, no gates"):
        assert results[name][0] > 1.5 * good[0] and results[name][1] > hi, name


def test_a_delayed_measurement_fused_late_equals_it_fused_on_time():
    """The buffer: a fix of time t_j fused when it arrives (after later IMU steps and a later
    measurement) gives bit for bit the state of fusing it at t_j, the later measurement
    re-applied in the re-propagation."""
    fl = Flight(21, 0.6)
    x0 = np.zeros(E.NX)
    x0[E.X_P], x0[E.X_V], x0[E.X_Q] = fl.p[0], fl.v[0], fl.q[0]
    P0 = np.diag(np.r_[np.full(3, 0.1), np.full(3, 0.1), np.full(3, 0.02), np.full(3, 0.2),
                       np.full(3, 0.01), 0.02, 0.02, 0.035, 0.5] ** 2)
    imus = [ImuSample(k * DT_US, tuple(fl.accel[k - 1]), tuple(fl.gyro[k - 1]), DT)
            for k in range(1, fl.n)]
    j, m = 200, 250                            # a GPS fix of tick j; a mocap pose of tick m
    gps = E.gps_position(fl.p[j] + 0.01, 0.02, 5.0)
    mocap = E.mocap_position(fl.p[m] - 0.002, 5e-4, 5.0)
    on_time, late = E.Eskf(), E.Eskf()
    on_time.initialise(0, x0, P0)
    late.initialise(0, x0, P0)
    for k, s in enumerate(imus, start=1):
        on_time.predict(s)
        late.predict(s)
        if k == j:
            on_time.fuse_one(j * DT_US, gps)
        if k == m:
            on_time.fuse_one(m * DT_US, mocap)
            late.fuse_one(m * DT_US, mocap)
    late.fuse_one(j * DT_US, gps)             # 0.2 s later, after the mocap pose
    assert np.array_equal(late.x, on_time.x) and np.array_equal(late.P, on_time.P)
    assert late.counters["replayed_steps"] == len(imus) - j
    # older than the buffer (0.3 s): dropped and counted, the state untouched
    x_before = late.x.copy()
    assert late.fuse_one(int(0.1 * 1e6), gps) is None
    assert late.counters["dropped_old"] == 1 and np.array_equal(late.x, x_before)


def test_determinism():
    fl = Flight(5, 4.0)
    a = Run(fl, ("gps", "baro", "mag", "mocap"), seed=3)
    b = Run(fl, ("gps", "baro", "mag", "mocap"), seed=3)
    assert np.array_equal(a.est.filter.x, b.est.filter.x)
    assert np.array_equal(a.est.filter.P, b.est.filter.P)
    assert a.est.vehicle_state() == b.est.vehicle_state()
    assert np.array_equal(a.e_p, b.e_p) and np.array_equal(a.e_th, b.e_th)


def test_gate_rejects_a_10_m_gps_jump():
    fl = Flight(6, 8.0)
    run = Run(fl, ("gps", "baro", "mag"), seed=6, gps_glitch=5.12)  # fixes at 0.12 + 0.2 j s
    counters = run.est.filter.counters
    assert counters.get("rejected_gps_pos", 0) == 1, counters
    glitch = [s for t, s in run.status if abs(t - 5.12) < 1e-6]
    assert glitch and glitch[0].flags & GPS_GLITCH and glitch[0].pos_horiz_ratio > 1.0
    assert not run.est.status().flags & GPS_GLITCH
    near = np.abs(run.t - 5.12) < 0.5
    assert np.max(np.abs(run.e_p[near, 0])) < 0.1          # the jump did not move the estimate


def test_gps_loss_for_5_s():
    """Fixes delivered in [10.0, 14.8) s are lost (they arrive at 0.12 + 0.2 j s): 5 s between
    the last fix before (9.92 s) and the first after (14.92 s)."""
    fl = Flight(7, 22.0)
    run = Run(fl, ("gps", "baro", "mag"), seed=7, gps_drop=[(10.0, 14.8)])
    lost = [t for t, sev, text in run.events if text == "GPS lost"]
    back = [t for t, sev, text in run.events if text == "GPS regained"]
    assert lost and 9.92 < lost[0] <= 9.92 + 0.5 + 1e-9, lost
    assert back and back[0] == pytest.approx(14.92)
    assert not any("invalid" in text for _, _, text in run.events)
    during = [(t, s) for t, s in run.status if 10.45 < t < 14.9]
    assert all(s.position_valid and not s.gps_ok for _, s in during)
    acc = [s.pos_horiz_accuracy_m for _, s in during]
    assert acc[-1] > 3.0 * acc[0]                            # dead reckoning error reported
    err = np.linalg.norm(run.e_p[(run.t > 10) & (run.t < 14.9), :2], axis=1)
    print(f"GPS lost 5 s: max horizontal error {err.max():.3f} m, reported 1σ at the end "
          f"{acc[-1]:.3f} m; reset_counter {run.est.reset_counter}")
    assert err.max() < 3.0 * acc[-1] + 0.05
    assert run.est.reset_counter == 1
    after = run.t > 17.0
    assert np.sqrt(np.mean(np.sum(run.e_p[after] ** 2, axis=1))) < 0.1
    st = run.est.status()
    assert st.gps_ok and st.position_valid
    # not ready to arm again until the GPS has been healthy for gps_check_s since its return
    assert run.est.why_not_ready().startswith("Preflight Fail: GPS checks not passed yet")


def test_gps_loss_longer_than_no_aid_timeout_invalidates_the_position():
    fl = Flight(8, 18.0)
    run = Run(fl, ("gps", "baro", "mag"), seed=8, gps_drop=[(6.0, 13.0)])
    invalid = [t for t, sev, text in run.events if text.startswith("position estimate invalid")]
    assert invalid and invalid[0] == pytest.approx(5.92 + 5.0, abs=0.003)   # the last fix + 5 s
    st = [s for t, s in run.status if 11.0 < t < 13.0]
    assert st and all(not s.position_valid and s.flags & CONST_POS_MODE for s in st)
    assert run.est.status().position_valid and not run.est.status().flags & CONST_POS_MODE


def test_mocap_loss_for_1_s():
    fl = Flight(9, 8.0)
    run = Run(fl, ("mocap",), seed=9, mocap_drop=[(4.0, 5.0)])
    lost = [t for t, sev, text in run.events if text == "Mocap lost"]
    back = [t for t, sev, text in run.events if text == "Mocap regained"]
    assert lost and 3.99 < lost[0] <= 3.99 + 0.2 + 1e-9, lost   # the last capture at 3.99 s
    assert back and back[0] == pytest.approx(5.0 + 0.004)
    during = [s for t, s in run.status if 4.3 < t < 5.0]
    assert during and all(s.position_valid and not s.mocap_ok for s in during)
    err = np.linalg.norm(run.e_p[(run.t > 4.0) & (run.t < 5.0)], axis=1)
    print(f"mocap lost 1 s: max position error {err.max() * 1e3:.2f} mm, reported 1σ "
          f"{during[-1].pos_horiz_accuracy_m * 1e3:.2f} mm")
    assert err.max() < 3.0 * during[-1].pos_horiz_accuracy_m
    assert run.est.reset_counter == 1
    assert run.rms("p") < 5e-3 and np.linalg.norm(run.e_p[-1]) < 1e-3


def test_covariance_stays_symmetric_positive_definite():
    fl = Flight(12, 30.0)
    est = Estimator(config_for(("gps", "baro", "mag", "mocap")), HZ)
    est.start_known(0, fl.state(0), 12)
    worst = math.inf
    for k in range(1, fl.n):
        est.on_frame(fl.frame(k, ("gps", "baro", "mag", "mocap")))
        if k % 500 == 0:
            P = est.filter.P
            assert np.array_equal(P, P.T)
            worst = min(worst, float(np.linalg.eigvalsh(P).min()))
            assert worst > 0.0, k
    print(f"60 s GPS+mocap+baro+mag: min eigenvalue of P {worst:.3e}")


def test_cost_of_predict_and_delayed_gps_fusion():
    """Prints the cost (µs, best of 5 batches) of one predict and of one GPS fix: position and
    velocity fused 0.12 s back, then 60 buffered IMU steps re-propagated."""
    fl = Flight(13, 1.0)
    est = Estimator(config_for(("gps", "baro", "mag", "mocap")), HZ)
    est.start_known(0, fl.state(0), 1)
    imus = [ImuSample(k * DT_US, tuple(fl.accel[k - 1]), tuple(fl.gyro[k - 1]), DT)
            for k in range(1, fl.n)]
    best_predict = math.inf
    for batch in range(5):
        t0 = time.perf_counter()
        for s in imus[batch * 100:(batch + 1) * 100]:
            est.filter.predict(s)
        best_predict = min(best_predict, (time.perf_counter() - t0) / 100 * 1e6)
    for s in imus[500:]:
        est.filter.predict(s)
    k = fl.n - 1
    gps = GpsSample(k * DT_US, tuple(fl.p[k - 60]), tuple(fl.v[k - 60]), 0.02, 0.035)
    best_fuse = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(10):
            est.on_gps(gps)
        best_fuse = min(best_fuse, (time.perf_counter() - t0) / 10 * 1e6)
    assert est.filter.counters["fused_gps_pos"] == 50
    mocap = MocapSample((k - 2) * DT_US, tuple(fl.p[k - 2]), tuple(fl.q[k - 2]), 5e-4, 1e-3)
    est.on_mocap(mocap)                        # warm-up
    best_mocap = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(10):
            est.on_mocap(mocap)
        best_mocap = min(best_mocap, (time.perf_counter() - t0) / 10 * 1e6)
    print(f"cost: one predict {best_predict:.1f} µs; one GPS fix (position + velocity fused "
          f"0.12 s back, 60 steps re-propagated) {best_fuse:.0f} µs; one mocap pose (position "
          f"+ attitude 4 ms back, 2 steps re-propagated) {best_mocap:.0f} µs")
    assert best_predict < 1000 and best_fuse < 50000 and best_mocap < 5000
