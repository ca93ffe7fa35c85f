"""`sitl`'s default vehicle (``ground``) on GPS, as PX4 SITL: the autopilot refuses to arm until
its estimator has aligned and the GPS checks have passed, says why, and then flies on its
estimate. Real processes on free ports, the ``gcs`` commands a user types."""

from __future__ import annotations

import re

import pytest

from sitl.supervisor import Pair
from tests.test_gcs_tools import explain, gcs_at


@pytest.fixture
def ground_pair(tmp_path):
    p = Pair("ground", speed=4.0, plant_port=0, gcs_port=0, gcs_remote="none", api_port=0,
             api_remote="none", data_dir=str(tmp_path), autopilot_extra=["--no-log"],
             echo=False)
    try:
        yield p
    finally:
        p.stop()


def test_arming_waits_for_the_estimator_then_it_flies_on_gps(ground_pair):
    out = gcs_at(ground_pair, "arm", "--wait-ready", "0")  # at once: still aligning
    assert out.returncode == 1 and "arm: DENIED" in out.stdout, explain(out)
    assert re.search(r"^vehicle: Preflight Fail: ", out.stdout, re.M), explain(out)

    out = gcs_at(ground_pair, "arm")  # asks again each second until the checks pass
    assert out.returncode == 0 and "arm: ACCEPTED" in out.stdout, explain(out)
    assert "estimator is not ready yet" in out.stdout, explain(out)

    out = gcs_at(ground_pair, "takeoff", "--alt", "2.5", "--wait")
    assert out.returncode == 0 and "takeoff: ACCEPTED" in out.stdout, explain(out)
    m = re.search(r"takeoff: at (\d+\.\d+) m", out.stdout)
    assert m and abs(float(m.group(1)) - 2.5) <= 0.21, explain(out)
    out = gcs_at(ground_pair, "land")
    assert out.returncode == 0 and "land: ACCEPTED" in out.stdout, explain(out)


def autopilot_in(tmp_path, scenario: str, saved: dict | None = None):
    """The autopilot process object for ``scenario`` with parameters ``saved`` in its data
    directory (as a PARAM_SET before a restart leaves them); its sockets closed after."""
    import json

    from autopilot.process import AutopilotProcess
    from autopilot.airframe import load_airframe
    tmp_path.mkdir(parents=True, exist_ok=True)
    if saved:
        (tmp_path / "params.json").write_text(json.dumps(saved))
    proc = AutopilotProcess(load_airframe(scenario), 0, ("127.0.0.1", 9), ("127.0.0.1", 0), None,
                            ("127.0.0.1", 0), None, 50, False, False, tmp_path, None)
    for endpoint in [proc.sim] + [link.endpoint for link in proc.links]:
        endpoint.close()
    return proc


def test_ekf2_en_chooses_the_estimator_at_the_next_start(tmp_path):
    """EKF2_EN defaults to the scenario's estimator; set (and saved), it chooses at the next
    start, as PX4's reboot-required EKF2 parameters; the other EKF2_* values reach the filter."""
    assert autopilot_in(tmp_path / "a", "ground").estimator is not None
    assert autopilot_in(tmp_path / "b", "ground_truth").estimator is None
    off = autopilot_in(tmp_path / "c", "ground", {"EKF2_EN": 0})
    assert off.estimator is None and off.commander.preflight is None
    on = autopilot_in(tmp_path / "d", "ground_truth", {"EKF2_EN": 1, "EKF2_GPS_DELAY": 80.0,
                                                         "IMU_GYRO_CUTOFF": 30.0})
    assert on.estimator is not None
    assert on.estimator.config.gps_delay_s == 0.08
    assert on.estimator.config.gyro_cutoff_hz == 30.0
    assert on.commander.preflight() == "Preflight Fail: ekf2 not aligned"
