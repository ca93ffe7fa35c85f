"""MAVLink 2 message signing: the key, the clock, and the check of received frames.

The secret key is the SHA-256 digest of a passphrase, as MAVProxy's ``signing setup
PASSPHRASE`` (``mavproxy_signing.passphrase_to_key``) and QGroundControl derive it; the
passphrase file holds the passphrase, one trailing newline (LF or CRLF) ignored.

A signed frame (incompat flag ``MAVLINK_IFLAG_SIGNED``, 0x01) ends with a 13-byte block: link
id (1 byte), timestamp (6 bytes, little-endian, 10 µs units since 2015-01-01 00:00:00 UTC) and
signature (the first 6 bytes of SHA-256(key + the frame up to and including the timestamp)).
Encoding is pymavlink's (``Codec(..., signing_key=...)``); the check of received frames is
``SigningGate``, not pymavlink's ``check_signature``, for two reasons: pymavlink stores a
frame's timestamp for its stream *before* it compares the signature, so one forged frame with a
far-future timestamp would lock the real ground station out; and it turns every refusal into
the same ``BAD_DATA``, where the autopilot counts unsigned, wrongly signed and replayed frames
apart.

Replay protection (MAVLink 2 signing spec): a stream is (system, component, link id); a frame
is accepted only when its timestamp is newer than the last one accepted from its stream; the
first frame of a new stream may be at most one minute older than the local clock (the wall
clock in signing units, or the newest timestamp accepted, whichever is later).
"""

from __future__ import annotations

import hashlib
import hmac
import time
from pathlib import Path

SIGNED_FLAG = 0x01                   # MAVLINK_IFLAG_SIGNED, in the header's incompat_flags
SIGNATURE_BLOCK_LEN = 13             # link id 1 + timestamp 6 + signature 6
SIGNATURE_LEN = 6
EPOCH_2015_UNIX_S = 1420070400       # 2015-01-01 00:00:00 UTC
TIMESTAMP_UNITS_PER_S = 100_000      # the timestamp counts 10 µs
NEW_STREAM_WINDOW = 60 * TIMESTAMP_UNITS_PER_S   # a new stream may be 1 minute behind
MAX_STREAMS = 256                    # streams remembered (only correctly signed ones add one)

UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad signature"
REPLAY = "replay"


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key: SHA-256 of the passphrase's bytes (MAVProxy, QGroundControl)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def read_passphrase(path: str | Path) -> str:
    """The passphrase in ``path``: the file's text without one trailing newline. ValueError
    for an empty passphrase (it would be a key everybody knows)."""
    text = Path(path).read_text(encoding="utf-8")
    if text.endswith("\n"):
        text = text[:-1]
        if text.endswith("\r"):
            text = text[:-1]
    if not text:
        raise ValueError(f"signing passphrase file {path} is empty")
    return text


def key_from_file(path: str | Path) -> bytes:
    return key_from_passphrase(read_passphrase(path))


def timestamp_now(now_unix_s: float | None = None) -> int:
    """The signing clock: 10 µs units since 2015-01-01 UTC (MAVProxy's get_signing_timestamp)."""
    now = time.time() if now_unix_s is None else now_unix_s
    return int((max(now, EPOCH_2015_UNIX_S) - EPOCH_2015_UNIX_S) * TIMESTAMP_UNITS_PER_S)


def signature(key: bytes, frame_to_timestamp: bytes) -> bytes:
    """The 6-byte signature of a frame (its bytes up to and including the timestamp)."""
    return hashlib.sha256(key + bytes(frame_to_timestamp)).digest()[:SIGNATURE_LEN]


def is_signed(frame: bytes) -> bool:
    """A MAVLink 2 frame with the signed flag set."""
    return len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & SIGNED_FLAG)


def signature_fields(frame: bytes) -> tuple[int, int]:
    """(link id, timestamp) of a signed frame."""
    block = frame[-SIGNATURE_BLOCK_LEN:]
    return block[0], int.from_bytes(block[1:7], "little")


def verify(key: bytes, frame: bytes) -> bool:
    """The frame is signed and its signature is right for ``key`` (no replay check)."""
    if not is_signed(frame) or len(frame) < 12 + SIGNATURE_BLOCK_LEN:
        return False
    return hmac.compare_digest(signature(key, frame[:-SIGNATURE_LEN]), frame[-SIGNATURE_LEN:])


class SigningGate:
    """The check of received frames on one signed link (see the module docstring).

    ``check(frame)`` -> None (accept) or the reason of the refusal: ``UNSIGNED``,
    ``BAD_SIGNATURE`` or ``REPLAY``. Only an accepted frame changes the state. (The
    operator's "refused" STATUSTEXT is rationed by the ground-station server, as every
    refusal's.)
    """

    def __init__(self, key: bytes, clock=timestamp_now) -> None:
        if len(key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self.key = bytes(key)
        self.clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}   # (sys, comp, link) -> timestamp
        self.newest = 0

    def check(self, frame: bytes) -> str | None:
        frame = bytes(frame)
        if not is_signed(frame) or len(frame) < 12 + SIGNATURE_BLOCK_LEN:
            return UNSIGNED
        if not hmac.compare_digest(signature(self.key, frame[:-SIGNATURE_LEN]),
                                   frame[-SIGNATURE_LEN:]):
            return BAD_SIGNATURE
        link_id, stamp = signature_fields(frame)
        stream = (frame[5], frame[6], link_id)
        last = self.streams.get(stream)
        if last is not None:
            if stamp <= last:
                return REPLAY
        elif stamp + NEW_STREAM_WINDOW < max(self.clock(), self.newest):
            return REPLAY  # a new stream more than a minute old: a recording
        if last is None and len(self.streams) >= MAX_STREAMS:
            self.streams.pop(min(self.streams, key=self.streams.get))
        self.streams[stream] = stamp
        self.newest = max(self.newest, stamp)
        return None


__all__ = ["SigningGate", "key_from_passphrase", "key_from_file", "read_passphrase",
           "timestamp_now", "verify", "is_signed", "signature_fields", "UNSIGNED",
           "BAD_SIGNATURE", "REPLAY"]
