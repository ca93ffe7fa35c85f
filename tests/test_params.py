"""The parameter table: names, scenario defaults, validation, persistence, wire encoding."""

import json
import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from autopilot.control.types import AttitudeLaw
from autopilot.params import (Parameters, ParamSpec, SetResult, build_table, from_wire, to_wire)
from sitl_plant.scenario import builtin_scenarios, load_scenario

SMC_NAMES = ["SMC_K1", "SMC_K2", "SMC_RHO1", "SMC_EPS1", "SMC_LAM_X", "SMC_LAM_Y", "SMC_LAM_Z",
             "SMC_KOM_X", "SMC_KOM_Y", "SMC_KOM_Z", "SMC_RHO2", "SMC_EPS2", "SMC_KQ",
             "SMC_ATT_LAW", "SMC_RATE_FF"]
OTHER_NAMES = ["MIS_TAKEOFF_ALT", "MPC_TKO_SPEED", "MPC_LAND_SPEED", "COM_DISARM_LAND",
               "COM_DISARM_PRFLT", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_FAIL_ACT_T",
               "MAV_SYS_ID", "MAV_COMP_ID",
               "SYS_AUTOSTART", "MAV_TYPE", "COM_RC_IN_MODE", "SYS_HITL"]


@pytest.fixture(scope="module")
def seed():
    return load_scenario("seed").controller


@pytest.fixture
def params(seed):
    return Parameters(build_table(seed, system_id=1))


def f32(x):
    return float(np.float32(x))


# --- the table ---------------------------------------------------------------------------


def test_names_short_unique_and_present(seed):
    table = build_table(seed, 1)
    names = [s.name for s in table]
    assert len(names) == len(set(names))
    assert all(len(n) <= 16 for n in names)
    for name in SMC_NAMES + OTHER_NAMES:
        assert name in names, name
    assert all(s.description.strip() and "\n" not in s.description for s in table)


def test_name_longer_than_16_is_rejected():
    with pytest.raises(ValueError, match="16"):
        ParamSpec("SMC_THIS_IS_TOO_LONG", "float", 1.0, 0.0, 2.0, "", "x")
    with pytest.raises(ValueError, match="outside"):
        ParamSpec("X", "float", 3.0, 0.0, 2.0, "", "default outside range")


def test_mav_types(params):
    assert params.spec("SMC_K1").mav_type == mavlink2.MAV_PARAM_TYPE_REAL32
    assert params.spec("SYS_AUTOSTART").mav_type == mavlink2.MAV_PARAM_TYPE_INT32
    assert isinstance(params.get("SYS_AUTOSTART"), int)
    assert isinstance(params.get("SMC_K1"), float)


def test_defaults_are_the_seed_controller(seed, params):
    assert params.get("SMC_K1") == seed.k1 == 2.0
    assert params.get("SMC_K2") == seed.k2
    assert params.get("SMC_RHO1") == seed.rho1
    assert params.get("SMC_EPS1") == seed.eps1
    assert (params.get("SMC_LAM_X"), params.get("SMC_LAM_Y"), params.get("SMC_LAM_Z")) \
        == tuple(seed.lambda_1_s)
    assert (params.get("SMC_KOM_X"), params.get("SMC_KOM_Y"), params.get("SMC_KOM_Z")) \
        == tuple(seed.k_omega_Nms)
    assert params.get("SMC_RHO2") == seed.rho2_Nm
    assert params.get("SMC_EPS2") == seed.eps2_rad_s
    assert params.get("SMC_KQ") == seed.k_q_Nm
    assert params.get("SMC_ATT_LAW") == 0 and seed.attitude_law is AttitudeLaw.CONSISTENT
    assert params.get("SMC_RATE_FF") == 1 and seed.rate_feedforward is True
    assert params.controller_config(seed) == seed


SEED_GAINS = {   # the seed's table of gains, copied here by hand (not read from any file)
    "SMC_K1": 2.0, "SMC_K2": 5.0, "SMC_RHO1": 5.0,
    "SMC_LAM_X": 10.0, "SMC_LAM_Y": 10.0, "SMC_LAM_Z": 10.0,          # Lambda = 10 I
    "SMC_KOM_X": 15.0, "SMC_KOM_Y": 15.0, "SMC_KOM_Z": 15.0,          # K_Omega = 15 I
    "SMC_RHO2": 15.0, "SMC_KQ": 15.0,
}
CHOSEN = {"SMC_EPS1": 0.05, "SMC_EPS2": 1.0}   # the seed leaves eps out: README, SPEC section 4


def test_the_seed_scenario_flies_the_seeds_own_numbers():
    """The table built from the seed scenario holds the seed's gains, and the scenario holds
    the seed's vehicle: a changed scenario file fails here, not only in the golden files."""
    params = Parameters(build_table(load_scenario("seed").controller, 1))
    assert {name: params.get(name) for name in SEED_GAINS} == SEED_GAINS
    assert {name: params.get(name) for name in CHOSEN} == CHOSEN
    assert params.get("SMC_ATT_LAW") == 0 and params.get("SMC_RATE_FF") == 1
    scenario = load_scenario("seed")
    c, v = scenario.controller, scenario.vehicle
    assert (c.mass_kg, c.gravity_m_s2, tuple(c.inertia_kg_m2)) == (3.0, 9.81, (0.039,) * 3)
    assert (v.mass_kg, v.gravity_m_s2, tuple(v.inertia_kg_m2)) == (3.0, 9.81, (0.039,) * 3)
    assert (c.position_hz, c.attitude_hz) == (100, 500)   # chosen (README)


@pytest.mark.parametrize("name", builtin_scenarios())
def test_every_builtin_scenario_round_trips(name):
    base = load_scenario(name).controller
    assert Parameters(build_table(base, 7)).controller_config(base) == base


def test_px4_and_identity_defaults(params):
    expected = {"MIS_TAKEOFF_ALT": 2.5, "MPC_TKO_SPEED": 1.5, "MPC_LAND_SPEED": 0.7,
                "COM_DISARM_LAND": 2.0, "COM_DISARM_PRFLT": 10.0, "COM_OF_LOSS_T": 1.0,
                "COM_OBL_RC_ACT": 4, "COM_FAIL_ACT_T": 5.0, "MAV_SYS_ID": 1, "MAV_COMP_ID": 1,
                "SYS_AUTOSTART": 4001, "MAV_TYPE": 2, "COM_RC_IN_MODE": 4, "SYS_HITL": 0}
    assert {n: params.get(n) for n in expected} == expected
    for name in ("MAV_SYS_ID", "MAV_COMP_ID", "SYS_AUTOSTART", "MAV_TYPE", "SYS_HITL"):
        assert params.spec(name).read_only
    assert not params.spec("COM_RC_IN_MODE").read_only


def test_system_id_is_the_given_one(seed):
    assert Parameters(build_table(seed, 42)).get("MAV_SYS_ID") == 42
    with pytest.raises(ValueError):
        build_table(seed, 0)


def test_lookup(params):
    names = params.names()
    assert len(params) == len(names)
    for i, name in enumerate(names):
        assert params.index(name) == i
        assert params.spec(i) is params.spec(name)
    with pytest.raises(KeyError):
        params.index("NOPE")
    with pytest.raises(KeyError):
        params.get("NOPE")
    with pytest.raises(IndexError):
        params.spec(len(params))
    with pytest.raises(IndexError):
        params.spec(-1)


# --- set: refusals and acceptance ----------------------------------------------------------


@pytest.mark.parametrize("name,value,words", [
    ("SMC_K1", 500.0, ["out of range", "[0.01, 100]", "1/s"]),
    ("SMC_K1", -1.0, ["out of range"]),
    ("SMC_K1", 0.0, ["out of range"]),
    ("SMC_EPS1", 0.0, ["out of range"]),
    ("SMC_K1", math.nan, ["finite"]),
    ("SMC_K1", math.inf, ["finite"]),
    ("SMC_K1", -math.inf, ["finite"]),
    ("SMC_K1", "3", ["not a number"]),
    ("SMC_K1", None, ["not a number"]),
    ("COM_OBL_RC_ACT", 2, ["not one of", "Land"]),
    ("COM_OBL_RC_ACT", 4.5, ["whole"]),
    ("SMC_ATT_LAW", 2, ["out of range"]),
    ("SMC_RATE_FF", 0.5, ["whole"]),
    ("COM_RC_IN_MODE", 5, ["out of range"]),
    ("COM_DISARM_LAND", -2.0, ["out of range"]),
    ("MAV_SYS_ID", 2, ["read-only"]),
    ("SYS_AUTOSTART", 4001, ["read-only"]),
])
def test_refused_set_changes_nothing(params, name, value, words):
    before = params.get(name)
    result = params.set(name, value)
    assert isinstance(result, SetResult)
    assert not result.ok
    assert result.value == before
    assert params.get(name) == before
    assert params.version == 0
    assert name in result.reason
    for word in words:
        assert word in result.reason, result.reason


def test_unknown_name_refused(params):
    result = params.set("SMC_NOPE", 1.0)
    assert not result.ok and result.value is None and "SMC_NOPE" in result.reason
    assert params.version == 0


def test_out_of_range_message_reads_well(params):
    assert params.set("SMC_K1", 500).reason == "SMC_K1 = 500 is out of range [0.01, 100] 1/s"


def test_accepted_set_changes_controller_config(seed, params):
    result = params.set("SMC_K1", 3.5)
    assert result.ok and result.value == 3.5 and params.get("SMC_K1") == 3.5
    assert params.version == 1
    assert params.set("SMC_LAM_Y", 12.0).ok
    assert params.set("SMC_ATT_LAW", 1).ok
    assert params.set("SMC_RATE_FF", 0.0).ok          # an integral float is fine for an int
    assert params.get("SMC_RATE_FF") == 0 and isinstance(params.get("SMC_RATE_FF"), int)
    assert params.set("COM_OBL_RC_ACT", np.int64(5)).ok
    assert isinstance(params.get("COM_OBL_RC_ACT"), int)
    assert params.version == 5
    cfg = params.controller_config(seed)
    assert cfg.k1 == 3.5
    assert cfg.lambda_1_s == (seed.lambda_1_s[0], 12.0, seed.lambda_1_s[2])
    assert cfg.attitude_law is AttitudeLaw.PRINTED
    assert cfg.rate_feedforward is False
    assert cfg.k2 == seed.k2 and cfg.mass_kg == seed.mass_kg
    assert cfg.position_hz == seed.position_hz and cfg.attitude_hz == seed.attitude_hz


def test_bounds_inclusive_and_float32_bound_accepted(params):
    assert params.set("SMC_K1", 100.0).ok
    # 0.01 as float32 is 0.00999999977..., just below the bound: accepted as the bound itself.
    result = params.set("SMC_K1", f32(0.01))
    assert result.ok and result.value == 0.01
    assert params.set("COM_DISARM_LAND", -1.0).ok      # -1 disables, as PX4
    assert not params.set("SMC_K1", 0.0099).ok


def test_wire_value_is_stored_as_it_arrives(params):
    wire = to_wire(params.spec("MPC_LAND_SPEED"), 0.9)
    assert params.set("MPC_LAND_SPEED", from_wire(params.spec("MPC_LAND_SPEED"), wire)).ok
    assert params.get("MPC_LAND_SPEED") == f32(0.9) != 0.9


# --- persistence ---------------------------------------------------------------------------


def test_save_load_round_trip(seed, tmp_path):
    path = tmp_path / "deep" / "dir" / "params.json"
    p = Parameters(build_table(seed, 1), path)
    assert p.set("SMC_K2", 6.25).ok
    assert p.set("SMC_ATT_LAW", 1).ok
    assert p.set("MIS_TAKEOFF_ALT", f32(3.3)).ok
    assert path.exists()
    stored = json.loads(path.read_text())
    assert stored["params"] == {"SMC_K2": 6.25, "SMC_ATT_LAW": 1, "MIS_TAKEOFF_ALT": f32(3.3)}

    q = Parameters(build_table(seed, 1), path)
    assert q.load() == []
    assert q.values() == p.values()
    assert q.version == 1
    assert isinstance(q.get("SMC_ATT_LAW"), int)
    assert q.controller_config(seed) == p.controller_config(seed)


def test_load_missing_file_is_defaults(seed, tmp_path):
    p = Parameters(build_table(seed, 1), tmp_path / "none.json")
    assert p.load() == []
    assert p.controller_config(seed) == seed and p.version == 0
    assert Parameters(build_table(seed, 1)).load() == []


@pytest.mark.parametrize("text", ["", "{not json", "[1, 2]", "null", '{"params": 3}',
                                  "\xff\xfe garbage"])
def test_corrupt_file_warns_and_uses_defaults(seed, tmp_path, text):
    path = tmp_path / "params.json"
    path.write_text(text, encoding="latin-1")
    p = Parameters(build_table(seed, 1), path)
    warnings = p.load()
    assert len(warnings) == 1 and str(path) in warnings[0]
    assert p.controller_config(seed) == seed
    assert p.version == 0


def test_bad_entries_are_ignored_with_a_warning(seed, tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"params": {"SMC_K1": 3.0, "SMC_K2": 1e9, "BOGUS": 1,
                                           "MAV_SYS_ID": 9, "SMC_EPS2": "x",
                                           "SMC_ATT_LAW": 7}}))
    p = Parameters(build_table(seed, 1), path)
    warnings = p.load()
    assert p.get("SMC_K1") == 3.0
    assert p.get("SMC_K2") == seed.k2 and p.get("MAV_SYS_ID") == 1
    assert p.get("SMC_EPS2") == seed.eps2_rad_s and p.get("SMC_ATT_LAW") == 0
    assert len(warnings) == 5
    for name in ("SMC_K2", "BOGUS", "MAV_SYS_ID", "SMC_EPS2", "SMC_ATT_LAW"):
        assert any(name in w for w in warnings), name


def test_flat_file_accepted(seed, tmp_path):
    path = tmp_path / "params.json"
    path.write_text('{"SMC_KQ": 12.0, "format_version": 1}')
    p = Parameters(build_table(seed, 1), path)
    assert p.load() == [] and p.get("SMC_KQ") == 12.0


def test_load_resets_values_not_in_the_file(seed, tmp_path):
    path = tmp_path / "params.json"
    p = Parameters(build_table(seed, 1), path)
    assert p.set("SMC_K1", 4.0).ok
    path.write_text("{}")
    assert p.load() == []
    assert p.get("SMC_K1") == seed.k1


def test_atomic_save_leaves_only_the_file(seed, tmp_path):
    path = tmp_path / "params.json"
    p = Parameters(build_table(seed, 1), path)
    for k in (2.5, 3.0, 3.5):
        assert p.set("SMC_K1", k).ok
    assert [f.name for f in tmp_path.iterdir()] == ["params.json"]
    assert json.loads(path.read_text())["params"] == {"SMC_K1": 3.5}
    assert p.set("SMC_K1", seed.k1).ok               # back to default: nothing stored
    assert json.loads(path.read_text())["params"] == {}
    assert [f.name for f in tmp_path.iterdir()] == ["params.json"]


def test_refused_set_does_not_write(seed, tmp_path):
    path = tmp_path / "params.json"
    p = Parameters(build_table(seed, 1), path)
    assert not p.set("SMC_K1", 1e6).ok
    assert not path.exists()


# --- wire encoding -------------------------------------------------------------------------


@pytest.mark.parametrize("value", [4001, -1, 0, 1, 2, 255, 10016, 2**31 - 1, -2**31])
def test_int_bytewise_round_trip(value):
    wire = to_wire("int", value)
    assert struct.pack("<f", wire) == struct.pack("<i", value)
    assert from_wire("int", wire) == value
    assert from_wire(mavlink2.MAV_PARAM_TYPE_INT32, wire) == value


def test_int_bytewise_survives_a_mavlink_message(params):
    spec = params.spec("SYS_AUTOSTART")
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msg = mavlink2.MAVLink_param_value_message(b"SYS_AUTOSTART", to_wire(spec, 4001),
                                               spec.mav_type, len(params),
                                               params.index("SYS_AUTOSTART"))
    decoded = mav.decode(bytearray(msg.pack(mav)))
    assert from_wire(decoded.param_type, decoded.param_value) == 4001
    assert not math.isclose(decoded.param_value, 4001)   # bytewise, not a cast


@pytest.mark.parametrize("value", [0.1, 2.0, -1.0, 0.05, 1e-3, 12345.678])
def test_float_round_trip(params, value):
    spec = params.spec("SMC_K1")
    wire = to_wire(spec, value)
    assert wire == f32(value)
    assert from_wire(spec, wire) == f32(value)
    assert from_wire("float", from_wire("float", wire)) == f32(value)


def test_from_wire_rejects_unknown_kind():
    with pytest.raises(ValueError):
        from_wire("double", 1.0)
