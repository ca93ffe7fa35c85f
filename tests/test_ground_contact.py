"""The ground as a contact: touchdowns reported (time, speed, tilt, tipped), an upright vehicle
resting and lifting off, a tilted one toppling to its side or its back and staying there; the
test-only ``impulse`` disturbance. In-process, the plant alone."""

import math

import numpy as np
import pytest

from autopilot import quaternion as quat
from autopilot.mixer import Mixer
from sitl_plant import disturbances
from sitl_plant.actuators import make_actuators
from sitl_plant.dynamics import TIP_OVER_DEG_DEFAULT, Contact, Plant
from sitl_plant.scenario import load_scenario
from autopilot.airframe import load_vehicle

VEHICLE = load_vehicle("seed_quad")
MIXER = Mixer(VEHICLE.arm_length_m, VEHICLE.yaw_moment_coeff_m)
HOVER_N = VEHICLE.mass_kg * VEHICLE.gravity_m_s2
OFF = (0.0, 0.0, 0.0, 0.0)


def plant_at(z, roll_deg=0.0, pitch_deg=0.0, yaw_deg=0.0, tip_over_deg=TIP_OVER_DEG_DEFAULT,
             actuator="ideal", ground_z_m=0.0):
    plant = Plant(VEHICLE, make_actuators(actuator, VEHICLE), 1000, ground_z_m=ground_z_m,
                  tip_over_deg=tip_over_deg)
    att = quat.from_euler_zyx(*(math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg)))
    plant.reset((1.0, -2.0, z), (0.0, 0.0, 0.0), att, (0.0, 0.0, 0.0))
    return plant


def fall(plant, command=OFF, max_steps=5000):
    for _ in range(max_steps):
        plant.step(command)
        if plant.state.on_ground:
            return plant.state
    raise AssertionError("never reached the ground")


def tilt_deg(attitude):
    x, y, z, w = attitude
    return math.degrees(math.acos(max(-1.0, min(1.0, w * w - x * x - y * y + z * z))))


def body_z(attitude):
    return quat.rotate(attitude, (0.0, 0.0, 1.0))


def test_an_upright_touchdown_stops_rests_and_is_reported():
    plant = plant_at(-0.5)
    st = fall(plant)
    assert st.position_m == (1.0, -2.0, 0.0) and st.velocity_m_s == (0.0, 0.0, 0.0)
    assert st.body_rate_rad_s == (0.0, 0.0, 0.0)
    c = st.contact
    assert isinstance(c, Contact) and plant.contacts == [c]
    assert c.time_s == st.time_s and not c.tipped and c.tilt_deg == pytest.approx(0.0, abs=1e-6)
    assert c.speed_m_s == pytest.approx(math.sqrt(2 * 9.81 * 0.5), abs=0.02)
    for _ in range(100):  # resting: the contact stays the latest one, nothing else is added
        assert plant.step(OFF).contact is c
    assert plant.contacts == [c] and plant.state.on_ground and not plant.tipped


def test_an_upright_vehicle_lifts_off_again_and_its_next_touchdown_is_a_second_contact():
    plant = plant_at(-0.2)
    fall(plant)
    for _ in range(300):
        plant.step(MIXER.mix(1.5 * HOVER_N, (0.0, 0.0, 0.0)))
    assert not plant.state.on_ground and plant.state.position_m[2] < -0.05
    fall(plant)
    assert len(plant.contacts) == 2 and not plant.contacts[1].tipped


def test_a_touchdown_tilted_under_the_tip_over_angle_rests_at_its_tilt_and_can_lift_off():
    plant = plant_at(-0.3, roll_deg=30.0, yaw_deg=40.0)
    att = plant.state.attitude
    st = fall(plant)
    assert not st.contact.tipped and st.contact.tilt_deg == pytest.approx(30.0, abs=1e-6)
    assert st.attitude == att  # no rotation in free fall without torque, none on contact
    for _ in range(500):
        plant.step(MIXER.mix(2.0 * HOVER_N, (0.0, 0.0, 0.0)))
    assert not plant.state.on_ground


@pytest.mark.parametrize("roll_deg, pitch_deg, rest_deg", [(60.0, 0.0, 90.0), (0.0, -50.0, 90.0),
                                                          (100.0, 20.0, 90.0),
                                                          (150.0, 0.0, 180.0),
                                                          (-170.0, 5.0, 180.0)])
def test_a_touchdown_tilted_beyond_the_angle_topples_to_its_side_or_back(roll_deg, pitch_deg,
                                                                       rest_deg):
    plant = plant_at(-0.3, roll_deg, pitch_deg, yaw_deg=25.0)
    before = body_z(plant.state.attitude)
    st = fall(plant)
    assert st.contact.tipped and plant.tipped
    assert st.contact.tilt_deg == pytest.approx(tilt_deg(plant_at(-1, roll_deg, pitch_deg,
                                                                 25.0).state.attitude), abs=1e-6)
    assert tilt_deg(st.attitude) == pytest.approx(rest_deg, abs=1e-6)
    after = body_z(st.attitude)
    if rest_deg == 90.0:  # it fell over the way it leaned
        lean = np.array(before[:2]) / np.hypot(*before[:2])
        assert np.allclose(np.array(after[:2]), lean, atol=1e-9)


def test_a_toppled_vehicle_never_lifts_off_whatever_its_thrust():
    plant = plant_at(-0.3, roll_deg=70.0)
    st = fall(plant)
    for cmd in (MIXER.mix(10 * HOVER_N, (0.0, 0.0, 0.0)), MIXER.mix(HOVER_N, (5.0, -5.0, 1.0))):
        for _ in range(1000):
            plant.step(cmd)
            assert plant.state.on_ground and plant.state.position_m == st.position_m
            assert plant.state.attitude == st.attitude
            assert plant.state.velocity_m_s == (0.0, 0.0, 0.0)
    assert len(plant.contacts) == 1


def test_the_tip_over_angle_is_a_parameter():
    plant = plant_at(-0.3, roll_deg=60.0, tip_over_deg=70.0)
    assert not fall(plant).contact.tipped
    with pytest.raises(ValueError, match="tip_over_deg"):
        plant_at(-0.3, tip_over_deg=0.0)
    with pytest.raises(ValueError, match="tip_over_deg"):
        plant_at(-0.3, tip_over_deg=95.0)


def test_a_vehicle_starting_on_the_ground_tilted_lies_toppled_without_a_touchdown():
    plant = plant_at(0.0, roll_deg=80.0)
    assert plant.tipped and plant.state.on_ground and plant.contacts == []
    assert tilt_deg(plant.state.attitude) == pytest.approx(90.0, abs=1e-9)
    plant = plant_at(0.0, roll_deg=10.0)
    assert not plant.tipped and plant.state.on_ground


def test_tip_over_deg_is_a_scenario_key(tmp_path):
    assert load_scenario("ground").tip_over_deg == TIP_OVER_DEG_DEFAULT == 45.0
    f = tmp_path / "s.toml"
    f.write_text('base = "ground"\n[plant]\ntip_over_deg = 30.0\n')
    assert load_scenario(str(f)).tip_over_deg == 30.0
    f.write_text('base = "ground"\n[plant]\ntip_over_deg = 120.0\n')
    with pytest.raises(ValueError, match="tip_over_deg"):
        load_scenario(str(f))


def test_the_plant_of_a_scenario_uses_its_tip_over_angle(tmp_path):
    from sitl_plant.plant import make_plant
    f = tmp_path / "s.toml"
    f.write_text('base = "ground"\n[plant]\ntip_over_deg = 30.0\n'
                 '[initial]\nattitude_rpy_deg = [40.0, 0.0, 0.0]\n')
    assert make_plant(load_scenario(str(f))).tipped


# --- the impulse disturbance -----------------------------------------------------------------


def test_the_impulse_acts_in_its_window_only():
    d = disturbances.Impulse(2.0, 0.1, torque_Nm=(20.0, 0.0, -1.0), force_N=(0.0, 3.0, 0.0))
    assert d.pure
    assert d.wrench(1.999) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert d.wrench(2.0) == ((0.0, 3.0, 0.0), (20.0, 0.0, -1.0))
    assert d.wrench(2.0999) == ((0.0, 3.0, 0.0), (20.0, 0.0, -1.0))
    assert d.wrench(2.1) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_the_impulse_adds_to_another_disturbance_from_a_scenario_table():
    d = disturbances.from_config({"kind": "impulse", "start_s": 1.0, "duration_s": 0.5,
                                  "torque_Nm": [0.0, 4.0, 0.0], "plus": {"kind": "seed"},
                                  "scale": 2.0})
    seed = disturbances.SeedDisturbance()
    assert d.pure
    assert d.wrench(0.5) == seed.wrench(0.5)
    (f, t), (sf, st) = d.wrench(1.2), seed.wrench(1.2)
    assert f == sf and t == (st[0], st[1] + 8.0, st[2])
    alone = disturbances.from_config({"kind": "impulse", "start_s": 0.0, "duration_s": 1.0,
                                      "force_N": [1.0, 2.0, 3.0]})
    assert alone.wrench(0.5) == ((1.0, 2.0, 3.0), (0.0, 0.0, 0.0))


@pytest.mark.parametrize("config, match", [
    ({"kind": "impulse", "duration_s": 1.0}, "start_s"),
    ({"kind": "impulse", "start_s": 1.0, "duration_s": -1.0}, "duration_s"),
    ({"kind": "impulse", "start_s": 1.0, "duration_s": 1.0, "torque_Nm": [1.0]}, "torque_Nm"),
    ({"kind": "impulse", "start_s": 1.0, "duration_s": 1.0, "plus": "seed"}, "plus"),
    ({"kind": "impulse", "start_s": 1.0, "duration_s": 1.0, "plus": {"kind": "gust"}}, "gust"),
])
def test_a_bad_impulse_table_is_refused_clearly(config, match):
    with pytest.raises(ValueError, match=match):
        disturbances.from_config(config)


def test_an_impulse_flips_a_vehicle_with_its_motors_off():
    """20 N.m of roll for 0.1 s on J = 0.039 kg m^2: 51 rad/s, as the impulse says (RK4 sees
    the window's end, t = 0.1 s, at the last step's final stage: 1/6 of a step less)."""
    d = disturbances.Impulse(0.0, 0.1, torque_Nm=(20.0, 0.0, 0.0))
    plant = Plant(VEHICLE, make_actuators("ideal", VEHICLE), 1000, d)
    plant.reset((0.0, 0.0, -100.0), (0.0, 0.0, 0.0), quat.IDENTITY, (0.0, 0.0, 0.0))
    for _ in range(100):
        plant.step(OFF)
    assert plant.state.body_rate_rad_s[0] == pytest.approx(20.0 * (0.1 - 0.001 / 6) / 0.039,
                                                           rel=1e-9)
