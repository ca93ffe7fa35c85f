"""The compiled fast path (issue 17) against the pure-Python reference, to the last bit.

Every golden scenario is flown on both paths of ``run_inprocess`` and every sample array must be
equal (``np.array_equal`` on float64: no tolerance), and the compiled path's samples must equal
the golden files themselves. The helpers the kernels use in place of CPython's own arithmetic
(libm's pow, CPython's hypot) are checked on random inputs.
"""

from __future__ import annotations

import math
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from autopilot import jit
from autopilot import trajectory_kernels as tk
from autopilot.trajectory import Hover, Lissajous, SmoothStart
from sitl.runner import SAMPLE_FIELDS, run_inprocess
from sitl_plant.scenario import load_scenario

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason=jit.MISSING_REASON)

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "data" / "golden_seed.npz"
STRIDE = {"seed": 1, "quad_x": 5, "seed_printed_law": 5, "ground_truth": 5}
"""tests/data/make_golden.py's strides (the golden file holds every STRIDE-th sample)."""
GOLDEN_SCENARIOS = ("seed", "quad_x", "seed_printed_law", "ground_truth")
REPRODUCTION_SCENARIOS = ("seed_no_rate_ff", "calm", "seed_ground", "quad_x_dob")
"""More of the idealized and real-vehicle worlds: flown on both paths (no golden file)."""


def _first_difference(name, a, b):
    bad = np.argwhere(~((a == b) | (np.isnan(a) & np.isnan(b))))
    i = tuple(bad[0])
    return f"{name}: first difference at {i}: {a[i]!r} vs {b[i]!r}"


def _assert_equal(reference: dict, compiled: dict) -> None:
    assert set(reference) == set(compiled) == set(SAMPLE_FIELDS)
    for name in SAMPLE_FIELDS:
        a, b = reference[name], compiled[name]
        assert a.shape == b.shape, name
        assert a.dtype == b.dtype == np.float64, name
        assert np.array_equal(a, b), _first_difference(name, a, b)


@pytest.mark.parametrize("name", GOLDEN_SCENARIOS)
def test_golden_scenarios_are_bit_identical_on_both_paths(name):
    scenario = load_scenario(name)
    reference = run_inprocess(scenario)
    compiled = run_inprocess(scenario, fast=True)
    assert reference.compiled == "" and compiled.compiled == "loop"
    _assert_equal(reference.samples, compiled.samples)
    golden = np.load(GOLDEN)
    for key in golden.files:
        scen, field = key.split("/")
        if scen == name:
            got = compiled.samples[field][::STRIDE[name]]
            assert np.array_equal(got, golden[key]), _first_difference(key, got, golden[key])


@pytest.mark.parametrize("name", REPRODUCTION_SCENARIOS)
def test_more_scenarios_are_bit_identical_or_refused_with_a_reason(name):
    from sitl import fast_runner
    scenario = load_scenario(name)
    reason = fast_runner.supports(scenario)
    if reason is not None:  # a flight the compiled loop cannot fly says why, and auto falls back
        with pytest.raises(ValueError, match="scenario"):
            run_inprocess(scenario, fast=True)
        assert not run_inprocess(scenario, fast="auto").compiled
        return
    _assert_equal(run_inprocess(scenario).samples, run_inprocess(scenario, fast=True).samples)


def test_a_mismatched_vehicle_and_a_scaled_disturbance_are_bit_identical():
    """A campaign's kind of flight: the plant's vehicle differs from the controller's model."""
    overrides = {"vehicle": {"mass_kg": 3.4, "inertia_kg_m2": [0.035, 0.043, 0.041],
                             "motor_time_constant_s": 0.009},
                 "disturbance": {"scale": 6.0}, "duration_s": 8.0,
                 "initial": {"attitude_rpy_deg": [30.0, -20.0, 40.0]}}
    scenario = load_scenario("quad_x", overrides)
    _assert_equal(run_inprocess(scenario).samples, run_inprocess(scenario, fast=True).samples)


@pytest.mark.parametrize("name", ("seed_gps", "seed_mocap"))
def test_a_flight_on_the_estimator_flies_its_kernels_bit_for_bit(name):
    """On the estimator the reference loop runs with the plant, the cascade and the ESKF's
    predict compiled: the samples (estimate and its error included) are the reference's."""
    scenario = load_scenario(name, {"duration_s": 4.0})
    reference = run_inprocess(scenario)
    compiled = run_inprocess(scenario, fast=True)
    assert compiled.compiled == "kernels" and reference.compiled == ""
    assert set(compiled.samples) == set(reference.samples)
    for key, a in reference.samples.items():
        assert np.array_equal(a, compiled.samples[key]), _first_difference(
            key, a, compiled.samples[key])


def test_another_controller_kind_is_refused_with_its_reason_and_auto_falls_back():
    scenario = load_scenario("seed_geometric", {"duration_s": 1.0})
    with pytest.raises(ValueError, match="geometric"):
        run_inprocess(scenario, fast=True)
    assert not run_inprocess(scenario, fast="auto").compiled
    with pytest.raises(ValueError, match="fast must be"):
        run_inprocess(scenario, fast="yes")


def test_sitl_simulate_fast_prints_the_reference_figures(tmp_path):
    """The CLI: `sitl simulate --fast` writes the same figures as without (speed aside)."""
    out = {}
    for label, extra in (("reference", []), ("fast", ["--fast"])):
        path = tmp_path / f"{label}.json"
        run = subprocess.run([sys.executable, "-m", "sitl.cli", "simulate", "--scenario", "seed",
                              "--set", "duration_s=6.0", "--json", str(path), *extra],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert run.returncode == 0, run.stderr
        import json
        out[label] = {k: v for k, v in json.loads(path.read_text()).items()
                      if "wall" not in k and "speed" not in k}
    assert out["fast"] == out["reference"]
    refused = subprocess.run([sys.executable, "-m", "sitl.cli", "simulate", "--scenario",
                              "seed_geometric", "--fast"], capture_output=True, text=True,
                             timeout=120, cwd=ROOT)
    assert refused.returncode == 2
    assert "--fast" in refused.stderr and "geometric" in refused.stderr


# --- the kernels' arithmetic helpers ----------------------------------------------------------

def test_py_hypot_is_cpythons_hypot_on_normal_numbers():
    rng = random.Random(17)
    for i in range(300_000):
        if i % 2:
            a, b = rng.uniform(-10.0, 10.0), rng.uniform(-10.0, 10.0)
        else:
            a = rng.uniform(-1.0, 1.0) * 10.0 ** rng.uniform(-300, 300)
            b = rng.uniform(-1.0, 1.0) * 10.0 ** rng.uniform(-300, 300)
        assert jit.py_hypot(a, b) == math.hypot(a, b), (a, b)
    for a, b in ((0.0, 0.0), (-0.0, 3.0), (math.inf, math.nan), (math.nan, 1.0), (3.0, 4.0),
                 (1e308, 1e308)):
        assert repr(jit.py_hypot(a, b)) == repr(math.hypot(a, b))


def test_libm_pow_is_cpythons_power_where_x_times_x_is_not():
    rng = np.random.default_rng(5)
    xs = rng.uniform(-100.0, 100.0, 100_000).tolist()
    assert any(x ** 2 != x * x for x in xs)  # why the kernels need it
    for y in (2.0, 3.0, 4.0, 0.5):
        for x in xs[:30_000]:
            x = abs(x) if y == 0.5 else x
            assert jit.libm_pow(x, y) == x ** y, (x, y)


def test_trajectory_kernels_give_the_reference_setpoints():
    sp = np.empty(tk.N_SETPOINT)
    shapes = [Lissajous(), Lissajous((1.5, 0.3), (0.9, 1.7), (0.2, -1.0), -0.25, (1.0, -2.0, 3.0),
                                     0.7), Hover((1.0, 2.0, -3.0), 1.2)]
    for trajectory in shapes:
        params = tk.trajectory_params(trajectory)
        for k in range(2000):
            t = k * 0.0137
            ref = trajectory.setpoint(t)
            tk.setpoint(params, t, sp)
            want = (*ref.position_m, *ref.velocity_m_s, *ref.acceleration_m_s2, ref.yaw_rad)
            assert [v.hex() for v in sp] == [float(v).hex() for v in want]
    assert "SmoothStart" in tk.supports(SmoothStart(Lissajous()))


def test_a_campaign_gives_the_same_rows_on_both_paths(tmp_path):
    """The campaign's default (the compiled loop where it can fly) changes no figure."""
    from sitl.campaign import load_spec, run_campaign
    spec = load_spec("robustness")
    spec.update(flights=3, duration_s=5.0)
    rows = {}
    for fast in (False, "auto"):
        spec["fast"] = fast
        done = run_campaign(spec, tmp_path / str(fast), progress=False, workers=1)
        assert len(done["rows"]) == 3 and all(r["status"] == "ok" for r in done["rows"])
        assert all(bool(r["compiled"]) == bool(fast) for r in done["rows"])
        rows[fast] = [repr(sorted((k, v) for k, v in r.items()  # repr: NaN equals NaN
                                  if "wall" not in k and "speed" not in k and k != "compiled"))
                      for r in done["rows"]]
    assert rows["auto"] == rows[False]


def test_sitl_demo_fast_flies_the_golden_demo_over_udp(tmp_path):
    """`sitl demo --fast`: plant and autopilot on their kernels, over UDP with the ground
    station streaming: the golden demo flight (made on the reference), to the last bit."""
    from sitl.demo import run_demo

    class Lines(list):
        def __bool__(self):  # an echo, even while empty
            return True

        def write(self, text):
            self.append(text)

        def flush(self):
            pass
    echo = Lines()
    _, samples = run_demo("seed", echo=echo, workdir=tmp_path, fast=True)
    out = "".join(echo)
    assert "compiled kernel" in out  # the plant said it flies its kernel
    golden = np.load(ROOT / "tests" / "data" / "golden_demo.npz")
    for key in golden.files:
        got = np.ascontiguousarray(samples[key.split("/", 1)[1]][::5])
        want = np.ascontiguousarray(golden[key])
        assert got.dtype == want.dtype and got.shape == want.shape, key
        assert np.array_equal(got.view(np.uint8), want.view(np.uint8)), key


def test_the_pair_on_sensors_flies_its_kernels_bit_for_bit(tmp_path):
    """`sitl demo --fast --scenario seed_gps`, the plant's physics and IMU and the autopilot's
    cascade and ESKF compiled: 2 s of its merged samples (the truth, the estimate and its
    error) are the reference pair's to the last bit. (HIL_SENSOR carries the IMU as float32,
    which hides a kernel's last-bit slip in the sample; tests/test_sensors.py holds the
    compiled IMU to the reference's doubles.)"""
    from sitl.demo import run_demo
    flights = {}
    for label, fast in (("reference", False), ("fast", True)):
        (tmp_path / label).mkdir()
        _, flights[label] = run_demo("seed_gps", echo=False, workdir=tmp_path / label,
                                     fast=fast, duration_s=2.0)
    reference, compiled = flights["reference"], flights["fast"]
    assert set(reference) == set(compiled) and "est_position_m" in reference
    assert len(reference["time_s"]) == 1001
    for name, a in reference.items():
        b = compiled[name]
        assert a.shape == b.shape and a.dtype == b.dtype, name
        assert np.array_equal(np.ascontiguousarray(a).view(np.uint8),
                              np.ascontiguousarray(b).view(np.uint8)), _first_difference(
                                  name, a, b)


def test_autopilot_fast_takes_a_ctrl_kind_without_a_kernel_to_the_reference_cascade(tmp_path):
    """`autopilot --fast` in flight, CTRL_KIND set to the geometric controller (no kernel): it
    says so (console and STATUSTEXT), flies on with the reference cascade, keeps the value."""
    from sitl.supervisor import Pair
    pair = Pair("seed", speed=4.0, plant_port=0, gcs_port=0, gcs_remote="none",
                data_dir=str(tmp_path / "data"), fast=True,
                autopilot_extra=["--onboard-trajectory", "--no-log"])
    try:
        host, port = pair.gcs_address
        out = subprocess.run([sys.executable, "-m", "gcs_tools", "param", "set", "--master",
                              f"udpout:{host}:{port}", "--timeout", "20", "CTRL_KIND", "1"],
                             capture_output=True, text=True, timeout=90,
                             stdin=subprocess.DEVNULL)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "CTRL_KIND = 1" in out.stdout
        pair.autopilot.wait_for_line(r"--fast: CTRL_KIND geometric flies on the reference "
                                     r"cascade", timeout_s=30.0)
        assert pair.plant.alive() and pair.autopilot.alive()
    finally:
        pair.stop()
