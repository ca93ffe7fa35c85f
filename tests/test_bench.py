"""The bench's own code, run small so it cannot rot: the socket floor's ping-pong, the traffic it
replays, and the ``--timing`` stamps of a real pair through the figures ``bench/run.py`` takes
from them. The bench's figures themselves are not asserted here (speed belongs to the bench)."""

from __future__ import annotations

import importlib.util
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from autopilot import timing
from autopilot.codec import Codec
from sitl_plant.plant import make_plant
from sitl_plant.scenario import load_scenario
from sitl.supervisor import Pair

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_run", ROOT / "bench" / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def traffic(bench):
    return bench.measure_traffic("seed", ticks=200)


def test_traffic_has_the_pairs_datagram_sizes(traffic):
    scenario = load_scenario("seed")
    st = make_plant(scenario).state
    codec = Codec(1, 0)
    state = codec.encode_odometry(0, st) + codec.encode_hil_sensor(
        0, st.specific_force_m_s2, st.body_rate_rad_s)
    assert traffic["state"][0] == len(state)
    assert traffic["attitude_hz"] == scenario.controller.attitude_hz
    assert len(traffic["actuator"]) == 200 and min(traffic["actuator"]) > 0
    every = traffic["telemetry_every_ticks"]
    sent = [i for i, n in enumerate(traffic["telemetry"]) if n]
    assert sent == list(range(0, 200, every))  # the fast streams, one datagram per period
    assert traffic["target"] > 0


@pytest.mark.parametrize("with_gcs", [True, False])
def test_socket_floor_ping_pong_runs(bench, traffic, with_gcs):
    out = bench.socket_floor(traffic, 1000, with_gcs=with_gcs, warmup=50)
    assert out["round_trips_per_s"] > 0
    assert out["speed_factor"] == pytest.approx(out["round_trips_per_s"] / 500)


@pytest.mark.parametrize("style", ["read", "epoll"])
@pytest.mark.parametrize("with_gcs", [True, False])
def test_socket_floor_waited_for_as_the_pair_waits(bench, traffic, with_gcs, style):
    """The exchange with the pair's waits (the plant's epoll, the autopilot's blocking read or
    epoll; recvfrom, sendto) runs every round trip and its ground-station answers; busy
    polling, or a style it does not know, is refused."""
    cpu = sorted(os.sched_getaffinity(0))[0]
    out = bench.socket_floor(traffic, 600, with_gcs=with_gcs, cpus=(cpu, cpu, cpu), warmup=50,
                             pair_waits=style)
    assert out["round_trips_per_s"] > 0
    assert out["speed_factor"] == pytest.approx(out["round_trips_per_s"] / 500)
    with pytest.raises(ValueError, match="busy"):
        bench.socket_floor(traffic, 10, pair_waits=style, busy=True)
    with pytest.raises(ValueError, match="read, epoll or None"):
        bench.socket_floor(traffic, 10, pair_waits="poll")


def test_alternated_floors_gives_one_slice_per_style_in_order(bench, traffic):
    cpu = sorted(os.sched_getaffinity(0))[0]
    read, epoll = bench.alternated_floors(traffic, 900, (cpu, cpu, cpu), ("read", "epoll"))
    for out in (read, epoll):
        assert out["round_trips_per_s"] > 0
        assert out["speed_factor"] == pytest.approx(out["round_trips_per_s"] / 500)


def test_socket_floor_pinned_to_one_cpu(bench, traffic):
    cpu = sorted(os.sched_getaffinity(0))[0]
    assert bench.socket_floor(traffic, 500, cpus=(cpu, cpu, cpu), warmup=50)["speed_factor"] > 0


def test_recorder_round_trip(tmp_path):
    rec = timing.TimingRecorder(("a", "b"), attitude_hz=500)
    add = rec.append("a")
    for x in (3, 5, 9):
        add(x)
    rec.save(str(tmp_path / "t.npz"))
    got = timing.load(str(tmp_path / "t.npz"))
    assert got["a"].tolist() == [3, 5, 9] and got["b"].size == 0 and int(got["attitude_hz"]) == 500
    assert timing.period_stats_ms(np.array([0, 2_000_000, 4_000_000]))["p50"] == 2.0


def test_timing_stamps_of_a_pair(bench, tmp_path):
    plant_npz, ap_npz = tmp_path / "plant.npz", tmp_path / "autopilot.npz"
    pair = Pair("seed", plant_port=0, gcs_port=0, gcs_remote="none", duration_s=1.0,
                plant_extra=["--timing", str(plant_npz)],
                autopilot_extra=["--onboard-trajectory", "--no-log", "--timing", str(ap_npz)],
                echo=False)
    try:
        assert pair.plant.wait(timeout_s=60.0) == 0
    finally:
        pair.stop()  # SIGTERM: the autopilot writes its stamps on the way out
    plant, ap = timing.load(str(plant_npz)), timing.load(str(ap_npz))
    steps = 500  # 1 s at 500 Hz: states for ticks 0..500, the last one unanswered
    assert plant["tick"].tolist() == list(range(steps + 1))
    sent, received = plant["state_sent_ns"], plant["actuator_received_ns"]
    assert received.size == steps
    assert np.all(np.diff(sent) > 0) and np.all(np.diff(received) > 0)
    assert np.all(received > sent[:-1]) and np.all(received < sent[1:])
    assert int(plant["start_ns"]) <= int(sent[0])
    assert ap["tick"].tolist() == list(range(steps + 1))  # the last state is stepped too
    rx, tx = ap["state_received_ns"], ap["actuator_sent_ns"]
    assert np.all(np.diff(rx) > 0) and np.all(tx >= rx)
    assert np.all(rx >= sent) and np.all(tx[:-1] <= received)
    done = ap["step_done_ns"]  # the step's telemetry after its answer, before the next state
    assert done.size == tx.size and np.all(done >= tx) and np.all(done[:-1] <= rx[1:])
    # the four phases (bench/step_phases.py) make up each step
    p = timing.lockstep_phases(plant, ap, skip_s=0.1)
    assert p["tick"].tolist() == list(range(50, steps))  # the start left out
    assert np.allclose(p["state"] + p["turn"] + p["answer"] + p["plant"], p["step"])
    calm = timing.calm_step_us(p, 10)
    assert p["step"][p["tick"] % 10 >= 5].min() <= calm <= p["step"][p["tick"] % 10 >= 5].max()
    assert min(p[k].min() for k in ("state", "turn", "answer", "plant", "after")) >= 0
    assert timing.position_stamps(ap).size == steps // 5 + 1
    figs = bench.realtime_figures(plant, ap)
    assert figs["realtime_missed_deadlines"] == 0  # unpaced: no deadlines
    for name in ("realtime_plant_period_p99_ms", "realtime_attitude_period_p99_ms",
                 "realtime_position_period_p99_ms", "state_to_actuator_latency_p99_ms"):
        assert math.isfinite(figs[name]) and figs[name] > 0


def test_bare_pairs_fly_the_in_process_flight_bit_for_bit(bench):
    """The bare pair (the physics and the cascade over bare sockets, the bench's measure of
    what the machine gives two such processes side by side) computes the in-process flight."""
    from sitl.runner import run_inprocess
    scenario = load_scenario("seed")
    cpu = sorted(os.sched_getaffinity(0))[0]
    out = bench.bare_pairs(2, 0.2, [cpu])
    ticks = round(0.2 * scenario.controller.attitude_hz)
    ref = run_inprocess(scenario).samples
    want = (tuple(ref["position_m"][ticks]), tuple(ref["attitude"][ticks]))
    assert out["speed_factor"] > 0
    assert [tuple(map(tuple, f)) for f in out["final"]] == [want, want]


def test_floor_fraction_ceiling_is_inprocess_over_floor_plus_inprocess(bench):
    fig = {"inprocess_speed_factor": 80.0, "socket_floor_speed_factor": 320.0,
           "socket_floor_unpinned_speed_factor": 40.0}
    assert bench.ceilings(fig) == {"floor_fraction_ceiling": 0.2,
                                   "floor_fraction_ceiling_unpinned": 80.0 / 120.0,
                                   "lockstep_ceiling_speed_factor": 64.0}
    assert bench.ceilings({"inprocess_speed_factor": 80.0}) == {}


def test_the_lockstep_ceiling_is_the_in_process_step_plus_the_floor_s(bench):
    fig = {"socket_floor_speed_factor": 160.0, "inprocess_speed_factor_seed_gps": 10.0,
           "inprocess_fast_speed_factor": 4000.0, "inprocess_fast_speed_factor_seed_gps": 40.0}
    out = bench.ceilings(fig)
    assert out == {"lockstep_ceiling_speed_factor_seed_gps": 1.0 / (1 / 10.0 + 1 / 160.0),
                   "lockstep_fast_ceiling_speed_factor": 1.0 / (1 / 4000.0 + 1 / 160.0),
                   "lockstep_fast_ceiling_speed_factor_seed_gps": 32.0}
    # each below both its in-process flight and the floor
    assert all(v < min(160.0, fig[k.replace("lockstep", "inprocess").replace("_ceiling", "")])
               for k, v in out.items())


def test_a_saved_run_s_table_gets_the_derived_figures_and_targets(bench, tmp_path):
    path = tmp_path / "run.json"
    path.write_text(json.dumps({
        "lockstep_speed_factor": 25.0, "lockstep_speed_factor_min": 24.0,
        "lockstep_speed_factor_max": 26.0, "inprocess_speed_factor": 80.0,
        "socket_floor_speed_factor": 320.0, "machine": {"git_commit": "abc1234"}}))
    rows = {line.split("|")[1].strip(" `"): line for line in
            bench.saved_table(str(path)).splitlines() if line.startswith("| `")}
    assert rows["lockstep_ceiling_speed_factor"].split("|")[2].strip() == "64"
    assert "FAIL" in rows["lockstep_speed_factor"] and "| 24 | 26 |" in rows[
        "lockstep_speed_factor"]
    assert "lockstep_speed_factor_min" not in rows
    assert "commit abc1234" in bench.saved_table(str(path))


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_codec_bench_times_every_case(capsys):
    codec_bench = _load("codec")
    assert codec_bench.main(["--number", "20"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert len(rows) == 1 + len(codec_bench.cases())  # the header, then one row per case
    assert all(float(row.rsplit("|", 2)[1]) > 0 for row in rows[1:])


def test_compare_exports_a_commit_without_touching_the_working_tree(tmp_path):
    compare = _load("compare")
    tree = compare.export("HEAD", tmp_path / "head")
    assert (tree / "autopilot" / "codec.py").is_file() and (tree / "pyproject.toml").is_file()


def test_profile_compare_divides_each_function_by_the_gauge_flight_by_flight():
    pc = _load("profile_compare")

    def flight(gauge_us, other_us, steps=1000):  # µs per step -> the flight's [ns, calls]
        return {"steps": steps, "roles": {"autopilot": {
            "Commander.update": [gauge_us * 1e3 * steps, steps],
            "Cascade.step": [other_us * 1e3 * steps, steps]}}}
    # the host twice as slow in the second flight of each: the ratios do not move
    runs = {"base": [flight(2.0, 6.0), flight(4.0, 12.0)],
            "head": [flight(2.0, 5.0), flight(4.0, 10.0)]}
    rows = pc.table(runs, ("autopilot", "Commander.update"))
    cascade = next(r for r in rows if "Cascade.step" in r).split("|")
    assert [c.strip() for c in cascade[3:8]] == ["9.00", "7.50", "3.000", "2.500", "-16.7 %"]
    gauge = next(r for r in rows if "Commander.update" in r).split("|")
    assert [c.strip() for c in gauge[5:8]] == ["1.000", "1.000", "+0.0 %"]
    with pytest.raises(ValueError, match="gauge"):
        pc.table(runs, ("autopilot", "Nowhere.called"))
    with pytest.raises(SystemExit):  # one commit twice: refused before anything is exported
        pc.main(["HEAD", "HEAD"])


def test_profile_compare_flies_both_trees_under_the_probes(capsys):
    pc = _load("profile_compare")
    assert pc.main(["HEAD", "--runs", "1", "--duration", "1"]) == 0
    out = capsys.readouterr().out
    gauge = next(line for line in out.splitlines() if "| Commander.update |" in line)
    assert gauge.split("|")[5].strip() == "1.000" and gauge.split("|")[6].strip() == "1.000"
    assert "| sitl-plant | Plant.advance |" in out and "| autopilot | Cascade.step |" in out
