"""MAVLink 2 signing on the ground-station links (``--signing-passphrase-file``).

Real processes on free ports: a pair started with a passphrase, a raw-socket "attacker" that
sends unsigned and wrongly signed arm, mode, parameter, target and command messages, an
observer on the configured remote that checks the telemetry is signed with the key, and a
ground station with the key that can still arm. In process: the counts by reason, and the
key derivation against MAVProxy's own. Every wait is bounded.
"""

from __future__ import annotations

import hashlib
import re
import time

import pytest
from pymavlink.dialects.v20 import common as M

from autopilot import signing
from autopilot.codec import Codec
from autopilot.px4_modes import FlightMode
from autopilot.udp import UdpEndpoint, wait_readable
from gcs_tools.client import Vehicle
from sitl.supervisor import Pair

PASSPHRASE = "correct horse battery staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()
WRONG_KEY = hashlib.sha256(b"not the passphrase").digest()
VEHICLE_SYS = 1
WAIT_S = 10.0
QUIET_S = 1.5
PARAM = "MIS_TAKEOFF_ALT"
PARAM_DEFAULT = 2.5
NAN = float("nan")


def passphrase_file(tmp_path, text=PASSPHRASE + "\n"):
    path = tmp_path / "passphrase"
    path.write_text(text)
    return str(path)


class Sender:
    """A raw ground station: its own socket and pymavlink MAVLink object, signing with
    ``key`` (None: unsigned)."""

    def __init__(self, address, key=None, sys_id=250, comp_id=190) -> None:
        self.address = address
        self.ep = UdpEndpoint("127.0.0.1", 0)
        self.mav = M.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 3
            self.mav.signing.timestamp = signing.timestamp_now()
        self.sent: list[bytes] = []

    def send(self, msg) -> bytes:
        frame = bytes(msg.pack(self.mav))
        self.ep.send(frame, self.address)
        self.sent.append(frame)
        return frame

    def resend(self, frame: bytes) -> None:
        self.ep.send(frame, self.address)

    def arm(self, value=1.0) -> bytes:
        return self.send(self.mav.command_long_encode(VEHICLE_SYS, 1,
                                                      M.MAV_CMD_COMPONENT_ARM_DISARM, 0, value,
                                                      0, 0, 0, 0, 0, 0))

    def everything(self) -> None:
        """Heartbeat, arm (LONG and INT), mode, parameter, target, takeoff."""
        m = self.mav
        self.send(m.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                     M.MAV_STATE_ACTIVE))
        self.arm()
        self.send(m.command_int_encode(VEHICLE_SYS, 1, M.MAV_FRAME_GLOBAL,
                                       M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 1.0, 0, 0, 0, 0,
                                       0, 0.0))
        main, sub = FlightMode.LOITER.value
        self.send(m.command_long_encode(VEHICLE_SYS, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0,
                                        0, 0))
        self.send(m.param_set_encode(VEHICLE_SYS, 1, PARAM.encode(), 7.0,
                                     M.MAV_PARAM_TYPE_REAL32))
        self.send(m.set_position_target_local_ned_encode(
            0, VEHICLE_SYS, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1001_1111_1000, 1.0, 2.0, -3.0,
            NAN, NAN, NAN, NAN, NAN, NAN, 0.0, NAN))
        self.send(m.command_long_encode(VEHICLE_SYS, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0,
                                        0, 0, NAN))
        self.send(m.command_long_encode(VEHICLE_SYS, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))

    def received(self, seconds: float) -> list[bytes]:
        """Every datagram that reaches this sender within ``seconds`` (bounded)."""
        deadline = time.monotonic() + seconds
        out = []
        while (left := deadline - time.monotonic()) > 0:
            if wait_readable([self.ep], left):
                got = self.ep.recv()
                while got is not None:
                    out.append(got[0])
                    got = self.ep.recv()
        return out

    def close(self) -> None:
        self.ep.close()


class Observer:
    """The configured remote (``--gcs-remote``): gets telemetry unasked; keeps raw frames."""

    def __init__(self) -> None:
        self.ep = UdpEndpoint("127.0.0.1", 0)
        self.codec = Codec(255, 190)

    @property
    def remote(self) -> str:
        return f"127.0.0.1:{self.ep.address[1]}"

    def wait(self, pred, timeout_s=WAIT_S, what="a message"):
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            if wait_readable([self.ep], min(left, 0.2)):
                got = self.ep.recv()
                while got is not None:
                    for msg in self.codec.parse(got[0]):
                        if pred(msg):
                            return msg
                    got = self.ep.recv()
        raise AssertionError(f"no {what} within {timeout_s:g} s")

    def statustext(self, needle, timeout_s=WAIT_S):
        return self.wait(lambda m: m.get_type() == "STATUSTEXT" and needle in m.text,
                         timeout_s, f"STATUSTEXT {needle!r}")

    def close(self) -> None:
        self.ep.close()


def vehicle_state(vehicle: Vehicle):
    """(armed, mode) from the vehicle's next HEARTBEAT."""
    vehicle.heartbeat_msg = None
    vehicle.wait_until(lambda: vehicle.heartbeat_msg is not None, WAIT_S, "no heartbeat")
    return vehicle.armed, vehicle.mode_name


@pytest.fixture
def observer():
    o = Observer()
    try:
        yield o
    finally:
        o.close()


def start_pair(tmp_path, observer, signed=True) -> Pair:
    return Pair("ground_truth", speed=2.0, plant_port=0, gcs_port=0, gcs_remote=observer.remote,
                data_dir=str(tmp_path / "data"), autopilot_extra=["--no-log"], echo=False,
                signing_passphrase_file=passphrase_file(tmp_path) if signed else None)


# --- key and gate, in process ---------------------------------------------------------------------

def test_the_key_is_mavproxys_sha256_of_the_passphrase(tmp_path):
    from MAVProxy.modules.mavproxy_signing import SigningModule
    mavproxy_key = SigningModule.passphrase_to_key(None, PASSPHRASE)
    assert signing.key_from_passphrase(PASSPHRASE) == mavproxy_key == KEY
    assert signing.key_from_file(passphrase_file(tmp_path)) == KEY        # newline stripped
    assert signing.key_from_file(passphrase_file(tmp_path, PASSPHRASE + "\r\n")) == KEY
    assert signing.key_from_file(passphrase_file(tmp_path, PASSPHRASE)) == KEY
    with pytest.raises(ValueError):
        signing.key_from_file(passphrase_file(tmp_path, "\n"))


def test_the_gate_refuses_unsigned_wrongly_signed_replayed_and_stale_frames():
    now = [signing.timestamp_now()]
    gate = signing.SigningGate(KEY, clock=lambda: now[0])

    def frame(key, stamp=None, link_id=0, sys_id=255):
        mav = M.MAVLink(None, srcSystem=sys_id, srcComponent=190)
        if key is not None:
            mav.signing.secret_key, mav.signing.sign_outgoing = key, True
            mav.signing.link_id = link_id
            mav.signing.timestamp = now[0] if stamp is None else stamp
        return bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))

    assert gate.check(frame(None)) == signing.UNSIGNED
    assert gate.check(frame(WRONG_KEY)) == signing.BAD_SIGNATURE
    good = frame(KEY)
    assert gate.check(good) is None
    assert gate.check(good) == signing.REPLAY                      # the same bytes again
    assert gate.check(frame(KEY, now[0] - 1)) == signing.REPLAY    # older than the last
    assert gate.check(frame(KEY, now[0] + 5)) is None
    # a forged far-future frame does not move the stream on (the signature is checked first)
    assert gate.check(frame(WRONG_KEY, now[0] + 10**9)) == signing.BAD_SIGNATURE
    assert gate.check(frame(KEY, now[0] + 6)) is None
    # a new stream: up to one minute behind the clock
    assert gate.check(frame(KEY, now[0] - 50 * 100_000, link_id=1)) is None
    assert gate.check(frame(KEY, now[0] - 61 * 100_000, link_id=2)) == signing.REPLAY
    tampered = bytearray(frame(KEY, now[0] + 100))
    tampered[12] ^= 1                                               # a payload bit flipped
    assert gate.check(bytes(tampered)) == signing.BAD_SIGNATURE


def test_signed_encoding_verifies_and_unsigned_is_unchanged():
    plain, keyed = Codec(1, 1), Codec(1, 1, signing_key=KEY)
    a = plain.encode_local_position_ned(10, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3))
    b = keyed.encode_local_position_ned(10, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3))
    assert a[2] == 0 and b[2] == signing.SIGNED_FLAG
    assert b[:2] == a[:2] and b[3:len(a) - 2] == a[3:-2]  # same frame (CRC aside), plus the block
    assert len(b) == len(a) + signing.SIGNATURE_BLOCK_LEN
    assert signing.verify(KEY, b) and not signing.verify(WRONG_KEY, b)
    stamps = [signing.signature_fields(keyed.encode_heartbeat())[1] for _ in range(5)]
    assert stamps == sorted(set(stamps))                           # strictly increasing
    assert abs(stamps[0] - signing.timestamp_now()) < 2 * 100_000  # on the wall clock
    (msg,) = plain.parse(b)                                        # parsed whole, not judged
    assert bytes(msg.get_msgbuf()) == b


def test_the_server_counts_refusals_by_reason_and_acts_on_none(tmp_path):
    from autopilot.process import AutopilotProcess
    from autopilot.airframe import load_airframe
    proc = AutopilotProcess(load_airframe("ground_truth"), 0, ("127.0.0.1", 9), ("127.0.0.1", 0),
                            None, ("127.0.0.1", 0), None, 50, False, False, tmp_path, None,
                            signing_key=KEY)
    server, link = proc.server, proc.links[0]
    assert proc.gcs_codec is not proc.codec and link.signing is not None

    def feed(sender):
        for frame in sender.sent:
            for msg in proc.gcs_codec.parse(frame):
                server.handle(link, msg, ("127.0.0.1", 9999))
        sender.sent.clear()

    for key, reason in ((None, "unsigned"), (WRONG_KEY, "bad signature")):
        s = Sender(("127.0.0.1", 9), key)
        s.everything()
        n = len(s.sent)
        feed(s)
        s.close()
        assert server.rejected.get(reason) == n
    assert server.received == 0 and link.peers == [] and proc.params.get(PARAM) == PARAM_DEFAULT
    assert proc.commander.mode is FlightMode.POSCTL and not proc.commander.armed
    good = Sender(("127.0.0.1", 9), KEY)
    frame = good.send(good.mav.param_set_encode(VEHICLE_SYS, 1, PARAM.encode(), 7.0,
                                                M.MAV_PARAM_TYPE_REAL32))
    feed(good)
    assert proc.params.get(PARAM) == pytest.approx(7.0) and server.received == 1
    proc.params.set(PARAM, PARAM_DEFAULT)
    good.sent.append(frame)                                        # the same bytes, replayed
    feed(good)
    assert server.rejected.get("replay") == 1 and proc.params.get(PARAM) == PARAM_DEFAULT
    good.close()
    for link_ in proc.links:
        link_.endpoint.close()
    proc.sim.close()


# --- real processes ---------------------------------------------------------------------------------

def test_signed_vehicle_refuses_unsigned_and_wrong_keys_and_replays(tmp_path, observer):
    pair = start_pair(tmp_path, observer)
    senders = []
    try:
        hb = observer.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT")
        frame = bytes(hb.get_msgbuf())
        assert frame[2] & signing.SIGNED_FLAG and signing.verify(KEY, frame)
        pos = observer.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", what="telemetry")
        assert signing.verify(KEY, bytes(pos.get_msgbuf()))

        for key, reason in ((None, "unsigned"), (WRONG_KEY, "bad signature")):
            s = Sender(pair.gcs_address, key)
            senders.append(s)
            s.everything()
            observer.statustext(f"{reason} message refused")
            assert s.received(QUIET_S) == []      # no ack, no telemetry: nothing learned

        key_vehicle = Vehicle(f"udpout:{pair.gcs_address[0]}:{pair.gcs_address[1]}", echo=None,
                              signing_key=KEY)
        senders.append(key_vehicle)
        key_vehicle.wait_heartbeat(WAIT_S)
        assert vehicle_state(key_vehicle) == (False, "POSCTL")
        assert key_vehicle.param_get(PARAM).value == pytest.approx(PARAM_DEFAULT)
        assert key_vehicle.refused == {}

        good = Sender(pair.gcs_address, KEY, sys_id=251)
        senders.append(good)
        arm = good.arm()                                   # correctly signed: it arms
        key_vehicle.wait_until(lambda: key_vehicle.armed, WAIT_S, "signed ARM did not arm")
        good.arm(0.0)
        key_vehicle.wait_until(lambda: not key_vehicle.armed, WAIT_S, "signed DISARM")
        good.resend(arm)                                   # a recording of the ARM
        observer.statustext("replay message refused")
        assert vehicle_state(key_vehicle)[0] is False
        key_vehicle.linger(0.5)
        assert not key_vehicle.armed
        assert key_vehicle.arm().accepted                 # the client signs as well
    finally:
        for s in senders:
            s.close()
        pair.stop()


def test_without_a_passphrase_nothing_is_signed_and_unsigned_commands_work(tmp_path, observer):
    pair = start_pair(tmp_path, observer, signed=False)
    s = Sender(pair.gcs_address)
    try:
        hb = observer.wait(lambda m: m.get_type() == "HEARTBEAT", what="HEARTBEAT")
        assert bytes(hb.get_msgbuf())[2] == 0
        pos = observer.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED", what="telemetry")
        assert bytes(pos.get_msgbuf())[2] == 0
        codec = Codec(250, 190)
        deadline = time.monotonic() + WAIT_S
        results = []
        while M.MAV_RESULT_ACCEPTED not in results and time.monotonic() < deadline:
            s.arm()            # unsigned, and obeyed (denied only until the state is valid)
            for data in s.received(0.3):
                results += [m.result for m in codec.parse(data) if m.get_type() == "COMMAND_ACK"]
        assert M.MAV_RESULT_ACCEPTED in results, results
    finally:
        s.close()
        pair.stop()


def test_mavproxy_with_the_passphrase_arms_a_signed_vehicle(tmp_path):
    from tests.test_mavproxy import Console, free_udp_port, mavproxy_command
    argv = mavproxy_command()
    port = free_udp_port()
    pair = Pair("ground_truth", speed=2.0, plant_port=0, gcs_port=0, gcs_remote=f"127.0.0.1:{port}",
                data_dir=str(tmp_path / "data"), autopilot_extra=["--no-log"], echo=False,
                signing_passphrase_file=passphrase_file(tmp_path, "mavproxy-passphrase\n"))
    console = None
    try:
        console = Console(argv + [f"--master=udp:127.0.0.1:{port}", "--nowait",
                                  f"--state-basedir={tmp_path}"], cwd=tmp_path)
        at = console.wait_for("online system 1")
        at = console.wait_for("Mode POSCTL", at)
        console.send("arm throttle")                    # unsigned: refused, and told so
        at = console.wait_for("unsigned message refused", at)
        time.sleep(1.5)  # a bounded window in which an accepted arm would have shown
        assert not re.search(r"^ARMED\b", console.text[at:], re.M)
        at = len(console.text)
        console.send("signing setup mavproxy-passphrase")   # MAVProxy: one word
        at = console.wait_for("Setup signing key", at)
        console.send("arm throttle")
        deadline = time.monotonic() + WAIT_S
        while not re.search(r"^ARMED\b", console.text[at:], re.M):
            assert time.monotonic() < deadline, f"MAVProxy never armed:\n{console.text[-3000:]}"
            time.sleep(0.05)  # polling the reader's buffer, bounded by the deadline
    finally:
        if console is not None:
            console.close()
        pair.stop()

