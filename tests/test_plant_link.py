"""The lockstep link between plant and autopilot: when the plant resends a state, how it tells a
needless resend from a lost datagram, which flight controller it follows, and how long the
autopilot holds the clock for a ground station. Real ``sitl-plant`` and
``autopilot`` processes; where a test needs a controller that misbehaves on purpose, a socket in
the test speaks real MAVLink 2 bytes through ``autopilot.codec``.
"""

from __future__ import annotations

import json
import math
import statistics
import time

from autopilot.codec import Codec
from autopilot.process import HEARTBEAT_PERIOD_S, HOLD_MAX_S
from autopilot.udp import UdpEndpoint, wait_readable
from sitl_plant.process import (PEER_SILENT_S, RESEND_FIRST_S, RESEND_QUICK, RESEND_S,
                                resend_wait_s)
from sitl.supervisor import Child, Pair, python_module

WAIT_S = 30.0


def _plant(*extra: str) -> tuple[Child, tuple[str, int]]:
    plant = Child("sitl-plant", python_module(
        "sitl_plant", "--scenario", "seed", "--port", "0", "--speed", "0", *extra), echo=False)
    m = plant.wait_for_line(r"flight controller on udp (\S+):(\d+)")
    return plant, (m.group(1), int(m.group(2)))


def _states(endpoint: UdpEndpoint, codec: Codec, until_s: float):
    """(arrival time, stamp) of each state datagram until ``until_s`` (monotonic)."""
    while (left := until_s - time.monotonic()) > 0:
        if not wait_readable([endpoint], left):
            continue
        while (got := endpoint.recv()) is not None:
            fast = Codec.decode_state_datagram(got[0])
            assert fast is not None, "the plant sends plain ODOMETRY + HIL_SENSOR datagrams"
            yield time.monotonic(), fast[0]


def test_resends_come_quick_then_back_off_to_the_cap_then_the_link_is_lost(tmp_path):
    """A controller that greets and then never answers: the state comes again after 2 ms five
    times, then after 4, 8, 16, 32 ms and every 50 ms (never earlier), until the link
    timeout."""
    summary = tmp_path / "plant.json"
    plant, address = _plant("--link-timeout", "0.6", "--summary", str(summary))
    ctl, codec = UdpEndpoint(), Codec(1, 1)
    try:
        ctl.send(codec.encode_heartbeat(), address)
        arrivals = []
        for t, stamp in _states(ctl, codec, time.monotonic() + WAIT_S):
            assert stamp == 0  # t = 0 is never answered, so it is the only step
            arrivals.append(t)
            if plant.proc.poll() is not None or len(arrivals) >= 16:
                break
        assert plant.wait(timeout_s=WAIT_S) == 3  # link lost
    finally:
        ctl.close()
        plant.stop()
    gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
    nominal = [resend_wait_s(k) for k in range(len(gaps))]
    print("resend gaps (ms):", [round(g * 1e3, 2) for g in gaps])
    assert nominal[:10] == [0.002] * 5 + [0.004, 0.008, 0.016, 0.032, RESEND_S]
    assert len(gaps) >= 12
    # Receive times are noisy (this process is scheduled too). A timer fires late on a loaded
    # machine, never early, so lower bounds on sums of gaps hold there; upper bounds are on
    # medians, which a late wake-up or two (one gap long, the next short) does not move.
    # Measured alone: quick 2.07-2.18 ms, backoff 4.4-32.3 ms, capped 50.1-56.4 ms.
    quick, backoff, capped = gaps[:5], gaps[5:9], gaps[9:]
    assert sum(quick) >= 5 * RESEND_FIRST_S - 2e-3
    assert statistics.median(quick) < 4 * RESEND_FIRST_S   # quick first: 2 ms, not 50
    assert sum(backoff) >= sum(nominal[5:9]) - 2e-3
    assert sum(capped) >= len(capped) * RESEND_S - 2e-3
    assert statistics.median(capped) <= 1.5 * RESEND_S     # capped: 50 ms, not doubling on
    # at t = 0 the controller may hold the clock for its first target: nothing counted
    assert json.loads(summary.read_text())["resends"] == 0


def _hold_then_answer(hold_at_stamp: int, hold_s: float, link_timeout_s: str, summary
                      ) -> tuple[int, float, set]:
    """A controller that answers every state at once, except the state stamped
    ``hold_at_stamp``: each copy of that one it answers with a HEARTBEAT only (as the autopilot
    holding its clock does), for ``hold_s``, then with its actuators. Returns the plant's exit
    status, how long the hold lasted (s) and the stamps answered."""
    plant, address = _plant("--duration", "0.02", "--link-timeout", link_timeout_s,
                            "--summary", str(summary))
    ctl, codec = UdpEndpoint(), Codec(1, 1)
    held_since = None
    answered = set()
    try:
        ctl.send(codec.encode_heartbeat(), address)
        deadline = time.monotonic() + WAIT_S
        while plant.proc.poll() is None and time.monotonic() < deadline:
            if not wait_readable([ctl], 0.05):
                continue
            while (got := ctl.recv()) is not None:
                stamp = Codec.decode_state_datagram(got[0])[0]
                now = time.monotonic()
                if stamp == hold_at_stamp and (held_since is None or now - held_since < hold_s):
                    held_since = now if held_since is None else held_since
                    ctl.send(codec.encode_heartbeat(), address)
                    continue
                ctl.send(codec.encode_actuators(stamp, (0.25,) * 4, True, lockstep=True),
                         address)
                answered.add(stamp)
        ended = time.monotonic()  # the plant's exit seen (within a 50 ms poll)
        status = plant.wait(timeout_s=WAIT_S)
    finally:
        ctl.close()
        plant.stop()
    return status, ended - held_since, answered


def test_a_clock_held_at_t0_with_heartbeats_outlasts_the_link_timeout_and_not_later(tmp_path):
    """At t = 0 a controller holding the clock for its first target (answering with HEARTBEATs)
    keeps the link beyond --link-timeout: the flight then runs to its end. Later in the flight
    HEARTBEATs alone do not: the plant reports the link lost (exit 3) after the timeout."""
    status, held_s, answered = _hold_then_answer(0, 1.5, "0.5", tmp_path / "a.json")
    assert status == 0 and held_s >= 1.5
    assert max(answered) == 20_000 and 0 in answered
    status, held_s, answered = _hold_then_answer(10_000, 1.5, "0.5", tmp_path / "b.json")
    assert status == 3 and 0.5 <= held_s < 1.5  # lost after 0.5 s, before the hold ended
    assert max(answered) == 8_000


def test_a_slow_answer_makes_a_needless_resend_not_a_lost_datagram(tmp_path):
    """A controller that answers every state it receives 8 ms late: each step is resent at
    2, 4 and 6 ms, its first answer arrives at 8 ms, the answers to the resends after it. The
    plant counts those resends as needless, not as lost datagrams: the last step's too, whose
    later answers come after its flight has ended (``PlantProcess.settle_resends``)."""
    summary = tmp_path / "plant.json"
    plant, address = _plant("--duration", "0.1", "--summary", str(summary))
    ctl, codec = UdpEndpoint(), Codec(1, 1)
    delay_s = 0.008
    try:
        ctl.send(codec.encode_heartbeat(), address)
        due: list[tuple[float, int]] = []  # (when to answer, stamp)
        deadline = time.monotonic() + WAIT_S
        while plant.proc.poll() is None and time.monotonic() < deadline:
            wait = (due[0][0] if due else deadline) - time.monotonic()
            if wait_readable([ctl], min(max(0.0, wait), 0.2)):
                while (got := ctl.recv()) is not None:
                    stamp = Codec.decode_state_datagram(got[0])[0]
                    due.append((time.monotonic() + delay_s, stamp))
            while due and due[0][0] <= time.monotonic():
                _, stamp = due.pop(0)
                ctl.send(codec.encode_actuators(stamp, (0.25,) * 4, True, lockstep=True),
                         address)
        assert plant.wait(timeout_s=WAIT_S) == 0
    finally:
        ctl.close()
        plant.stop()
    s = json.loads(summary.read_text())
    print(f"8 ms answers: {s}")
    assert s["sim_time_s"] == 0.1
    assert s["resends"] > 0
    assert s["lost_datagrams"] == 0 and s["needless_resends"] == s["resends"]


def _late_hold(summary, drop_original: bool) -> dict:
    """A controller that answers every state at once but the one stamped 10 ms, which it reads
    only once the plant's first resend of it has come too (a loaded autopilot), or, with
    ``drop_original``, never reads (lost) while reading its resends as they come. It holds
    that step as ``autopilot --hold-for-target`` does (a HEARTBEAT for each copy read) for
    20 ms from its first read, then answers it, and answers the copies read after that from
    its "cache". Returns the plant's summary."""
    plant, address = _plant("--duration", "0.04", "--summary", str(summary))
    ctl, codec = UdpEndpoint(), Codec(1, 1)
    held_at = 10_000
    hold_s = 0.02
    reading = released = None  # when the held step's copies began to be read; its answer
    queued = 0  # the held step's copies come and not yet read

    def answer(stamp: int) -> None:
        ctl.send(codec.encode_actuators(stamp, (0.25,) * 4, True, lockstep=True), address)
    try:
        ctl.send(codec.encode_heartbeat(), address)
        deadline = time.monotonic() + WAIT_S
        while plant.proc.poll() is None and time.monotonic() < deadline:
            if wait_readable([ctl], 0.001):
                while (got := ctl.recv()) is not None:
                    stamp = Codec.decode_state_datagram(got[0])[0]
                    if stamp != held_at:
                        answer(stamp)
                        continue
                    if drop_original and reading is None:
                        reading = time.monotonic()  # the first copy, lost on the way
                        continue
                    queued += 1
            now = time.monotonic()
            if reading is None and queued >= 2:  # the state and its first resend: read them
                reading = now
            while queued and reading is not None:
                queued -= 1
                if released is None:
                    ctl.send(codec.encode_heartbeat(), address)  # held: "I have it"
                else:
                    answer(held_at)  # from the "cache"
            if released is None and reading is not None and now - reading >= hold_s:
                released = now
                answer(held_at)
        assert plant.wait(timeout_s=WAIT_S) == 0
    finally:
        ctl.close()
        plant.stop()
    s = json.loads(summary.read_text())
    assert s["sim_time_s"] == 0.04
    return s


def test_a_state_held_after_a_late_read_is_not_lost_and_one_lost_on_the_way_is(tmp_path):
    """The plant resends a state its controller reads late and then holds: the copies the
    controller says it holds (a HEARTBEAT each) show the resends made before it had read the
    state needless, so nothing is counted lost (a suite run on a loaded host once counted one
    in a ``sitl demo`` flight). The same hold of a state whose first copy was lost on the way
    counts that one lost: one copy fewer is acknowledged."""
    s = _late_hold(tmp_path / "late.json", drop_original=False)
    print(f"read late, then held: {s}")
    # resent before the read (needless) and during the hold (held), none lost
    assert s["lost_datagrams"] == 0, s
    assert s["needless_resends"] >= 1 and s["held_resends"] >= 1, s
    s = _late_hold(tmp_path / "lost.json", drop_original=True)
    print(f"first copy lost, then held: {s}")
    assert s["held_resends"] >= 1, s
    assert s["lost_datagrams"] == 1, s


def test_a_live_autopilot_holding_the_clock_keeps_the_plant_from_a_second_one(tmp_path):
    """The first autopilot holds t = 0 for a target stream that never comes
    (``--hold-for-target``); a second one greets the plant all the while. The plant stays with
    the live one; once that one is killed and silent for ``PEER_SILENT_S`` the second takes
    the flight over and flies it to the end."""
    summary = tmp_path / "plant.json"
    plant, address = _plant("--duration", "1", "--summary", str(summary))
    sim = f"{address[0]}:{address[1]}"
    first = second = None

    def autopilot(name: str, *extra: str) -> Child:
        return Child(name, python_module(
            "autopilot", "--scenario", "seed", "--sim", sim, "--gcs-port", "0", "--api-port",
            "0", "--gcs-remote", "none", "--api-remote", "none", "--no-log",
            "--data-dir", str(tmp_path / name), *extra), echo=False)
    try:
        first = autopilot("first", "--hold-for-target")
        m = plant.wait_for_line(r"flight controller at (\S+):(\d+)", WAIT_S)
        first_address = f"{m.group(1)}:{m.group(2)}"
        second = autopilot("second", "--onboard-trajectory")
        m = plant.wait_for_line(r"ignoring a flight controller at (\S+):(\d+): the one at "
                                r"(\S+) is live|flight controller now at", WAIT_S)
        assert m.group(0).startswith("ignoring"), "the plant left a live autopilot"
        assert m.group(3) == first_address
        second_address = f"{m.group(1)}:{m.group(2)}"
        killed = time.monotonic()
        first.proc.kill()
        first.wait()
        m = plant.wait_for_line(r"flight controller now at (\S+):(\d+)", WAIT_S)
        taken = time.monotonic()
        assert f"{m.group(1)}:{m.group(2)}" == second_address
        # not before the first fell silent: its last greeting came at most a period before
        assert taken - killed >= PEER_SILENT_S - HEARTBEAT_PERIOD_S
        assert plant.wait(timeout_s=WAIT_S) == 0
        assert second.alive()
    finally:
        for child in (second, first, plant):
            if child is not None:
                child.stop()
    s = json.loads(summary.read_text())
    print(f"taken over {taken - killed:.2f} s after the kill; plant {s}")
    assert s["sim_time_s"] == 1.0 and s["foreign_greetings"] > 0


def test_a_target_stream_that_ends_early_holds_the_clock_once_not_every_step(tmp_path):
    """``--hold-for-target`` with a stream that stops at 1 s of a 3 s flight: the step after
    the stream's end is held for ``HOLD_MAX_S`` of wall time, then the flight goes on at full
    speed (it held every later step for as long before)."""
    summary = tmp_path / "plant.json"
    pair = Pair("seed", plant_port=0, gcs_port=0, gcs_remote="none", duration_s=3.0,
                plant_extra=["--summary", str(summary)],
                autopilot_extra=["--hold-for-target", "--no-log"], echo=False)
    gcs = None
    try:
        host, port = pair.gcs_address
        gcs = Child("gcs", python_module(
            "gcs_tools", "lissajous", "--master", f"udpout:{host}:{port}", "--t0", "0",
            "--duration", "1"), echo=False)
        assert gcs.wait(timeout_s=WAIT_S) == 0
        ended = time.monotonic()
        assert pair.plant.wait(timeout_s=WAIT_S) == 0  # held at every step, it took minutes
        took = time.monotonic() - ended
    finally:
        if gcs is not None:
            gcs.stop()
        pair.stop()
    s = json.loads(summary.read_text())
    print(f"the plant ended {took:.2f} s after the stream; plant {s}")
    assert s["sim_time_s"] == 3.0
    # One hold, counted in the plant's resends rather than timed: a hold of HOLD_MAX_S, plus
    # up to 1 s for a loaded host to end it, is resent at most one_hold (67) times (41-48
    # measured); a late timer only makes fewer, a second hold twice as many (about 92).
    one_hold = sum(1 for _ in _resend_schedule(HOLD_MAX_S + 1.0))
    assert 0 < s["held_resends"] <= one_hold, (s["held_resends"], one_hold)
    assert took >= HOLD_MAX_S - 0.5   # the hold itself (it may have begun before `ended`)
    # The autopilot told the plant it holds the state, for each copy it read: its resends then
    # are not losses, nor those made before a loaded autopilot had read the state (the copies
    # acknowledged show them needless: test_a_state_held_after_a_late_read_is_not_lost_...;
    # before that, 2 of 53 resends were counted lost once on a busy host).
    assert s["lost_datagrams"] == 0 and s["held_resends"] > RESEND_QUICK + 1, s


def _resend_schedule(seconds: float):
    """The plant's resends of one unanswered step within ``seconds`` (their times)."""
    t, k = 0.0, 0
    while (t := t + resend_wait_s(k)) <= seconds:
        yield t
        k += 1


def _bad_odometry(codec: Codec, stamp: int, state, **changes) -> bytes:
    """An ODOMETRY through the codec, fields in ``changes`` overriding the good ones."""
    from pymavlink.dialects.v20 import common as mavlink2
    fields = dict(time_usec=stamp, frame_id=mavlink2.MAV_FRAME_LOCAL_NED,
                  child_frame_id=mavlink2.MAV_FRAME_LOCAL_NED, x=0.0, y=0.0, z=-1.0,
                  q=[1.0, 0.0, 0.0, 0.0], vx=0.0, vy=0.0, vz=0.0, rollspeed=0.0,
                  pitchspeed=0.0, yawspeed=0.0, pose_covariance=[math.nan] + [0.0] * 20,
                  velocity_covariance=[math.nan] + [0.0] * 20)
    fields.update(changes)
    return codec._pack(codec._mav.odometry_encode(**fields))


def test_the_autopilot_flies_only_on_good_states_from_its_plant(tmp_path):
    """The test is the plant here. Bad ODOMETRY from the plant's address (NaN attitude, a
    frame it does not fly in) and a good one from another address get no actuator answer and
    leave the autopilot running; then a good state from the plant is answered at once."""
    plant, other, codec = UdpEndpoint(), UdpEndpoint(), Codec(1, 0)
    sim = f"{plant.address[0]}:{plant.address[1]}"
    ap = Child("autopilot", python_module(
        "autopilot", "--scenario", "seed", "--sim", sim, "--gcs-port", "0", "--api-port", "0",
        "--gcs-remote", "none", "--api-remote", "none", "--no-log", "--onboard-trajectory",
        "--data-dir", str(tmp_path / "data")), echo=False)
    try:
        ap.wait_for_line(r"ground-station link udp")
        deadline = time.monotonic() + WAIT_S
        ap_address = None
        while ap_address is None and time.monotonic() < deadline:  # its hello (HEARTBEAT)
            if wait_readable([plant], 0.2) and (got := plant.recv()) is not None:
                ap_address = got[1]
        assert ap_address is not None
        good = _bad_odometry(codec, 0, None)
        for data in (_bad_odometry(codec, 0, None, q=[math.nan, 0.0, 0.0, 0.0]),
                     _bad_odometry(codec, 0, None, frame_id=8),       # BODY_NED pose
                     _bad_odometry(codec, 0, None, child_frame_id=9)):  # BODY_OFFSET_NED
            plant.send(data, ap_address)
        other.send(good, ap_address)  # a good state, but not from the plant
        m = ap.wait_for_line(r"ignoring datagrams on the simulator link from (\S+):(\d+)")
        assert (m.group(1), int(m.group(2))) == other.address
        plant.send(good, ap_address)
        answers = []
        end = time.monotonic() + WAIT_S
        while not answers and time.monotonic() < end:
            if wait_readable([plant, other], 0.2):
                for endpoint in (plant, other):
                    while (got := endpoint.recv()) is not None:
                        fast = Codec.decode_actuators_datagram(got[0])
                        if fast is not None:
                            answers.append((endpoint is plant, fast[0]))
        # the one answer: to the plant, for the good state (t = 0); none for the others
        assert answers == [(True, 0)]
        assert ap.alive()
    finally:
        ap.stop()
        plant.close()
        other.close()
    out = "".join(ap.output)
    assert "ignoring a bad ODOMETRY on the simulator link" in out
    assert "ignored 1 datagrams from elsewhere than the plant, 3 bad ODOMETRY" in out
