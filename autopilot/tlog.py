"""Telemetry log writer: the ``.tlog`` format of MAVProxy and QGroundControl.

Format
------
A ``.tlog`` is a plain sequence of records, nothing before, between or after them::

    record = timestamp (8 bytes, big-endian uint64: wall-clock µs since the Unix epoch)
             + exactly one raw MAVLink frame (as it was on the wire, CRC and signature included)

pymavlink's ``mavutil.mavlink_connection("x.tlog")`` (``mavlogfile``), ``mavlogdump.py`` and
MAVExplorer read it; the timestamp becomes each message's ``_timestamp`` (s). MAVProxy keeps
the two low bits of the timestamp for a link number; this writer clears them (link 0), so a
timestamp is exact to 4 µs.

Frames
------
A datagram (or any buffer handed to ``TlogWriter.write``) may hold several concatenated frames;
the autopilot sends bundles. They are split by header arithmetic alone (no CRC check, no
decoding, so it keeps up at 50-250 Hz):

- MAVLink 2: ``0xFD``, len, incompat_flags, compat_flags, seq, sysid, compid, msgid (3 bytes,
  little-endian), payload (len bytes), CRC (2 bytes), then 13 signature bytes when
  incompat_flags has bit 0x01 (MAVLINK_IFLAG_SIGNED). A frame with any other incompat bit set
  is not a frame this protocol version may accept; its 0xFD is treated as stray data.
- MAVLink 1: ``0xFE``, len, seq, sysid, compid, msgid, payload (len bytes), CRC (2 bytes).

Bytes that are not part of a whole frame are dropped and counted in ``dropped_bytes``: a stray
byte before a start marker is dropped alone (the scan resumes at the next byte); a frame cut
short by the end of the buffer is dropped with everything after its start (a buffer is one
datagram, which ends where its last frame ends; a frame is never continued across buffers).

Durability: the file is flushed when ``flush_period_s`` of wall time (monotonic clock) has
passed since the last flush, so a killed process loses at most that much telemetry (the
operating system keeps what was flushed even under SIGKILL); ``close`` flushes and closes.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Sequence
from pathlib import Path

MAVLINK2_STX = 0xFD
MAVLINK1_STX = 0xFE
MAVLINK2_HEADER_BYTES = 10  # STX .. msgid
MAVLINK1_HEADER_BYTES = 6  # STX .. msgid
CRC_BYTES = 2
SIGNATURE_BYTES = 13
MAVLINK_IFLAG_SIGNED = 0x01
TIMESTAMP_BYTES = 8
LINK_BITS_MASK = 0x3  # MAVProxy's link number in the timestamp's low bits; written as 0
DEFAULT_FLUSH_PERIOD_S = 0.5

_TIMESTAMP = struct.Struct(">Q")


def split_frames(data: bytes) -> tuple[list[bytes], int]:
    """Split a buffer of concatenated MAVLink 1/2 frames: (frames in order, bytes dropped).

    Header arithmetic only (see the module docstring): the frames are not CRC-checked.
    """
    frames: list[bytes] = []
    n = len(data)
    i = 0
    dropped = 0
    while i < n:
        stx = data[i]
        if stx == MAVLINK2_STX:
            if i + 3 > n:  # not even the flags: a cut frame
                dropped += n - i
                break
            flags = data[i + 2]
            if flags & ~MAVLINK_IFLAG_SIGNED:
                dropped += 1
                i += 1
                continue
            size = MAVLINK2_HEADER_BYTES + data[i + 1] + CRC_BYTES
            if flags & MAVLINK_IFLAG_SIGNED:
                size += SIGNATURE_BYTES
        elif stx == MAVLINK1_STX:
            if i + 2 > n:
                dropped += n - i
                break
            size = MAVLINK1_HEADER_BYTES + data[i + 1] + CRC_BYTES
        else:
            dropped += 1
            i += 1
            continue
        if i + size > n:
            dropped += n - i
            break
        frames.append(bytes(data[i:i + size]))
        i += size
    return frames, dropped


class TlogWriter:
    """Append MAVLink frames to a ``.tlog`` file, one timestamped record per frame.

    path : the file; its parent directories are created, an existing file is replaced.
    flush_period_s : flush when this much wall time has passed since the last flush.

    Counters: ``frames_written`` (records), ``dropped_bytes`` (bytes that were not a whole
    frame). Usable as a context manager (closes on exit).
    """

    def __init__(self, path: str | os.PathLike, flush_period_s: float = DEFAULT_FLUSH_PERIOD_S
                 ) -> None:
        if not flush_period_s >= 0.0:
            raise ValueError(f"flush_period_s must be >= 0, got {flush_period_s!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_period_s = float(flush_period_s)
        self.frames_written = 0
        self.dropped_bytes = 0
        self._file = open(self.path, "wb")
        self._last_flush = time.monotonic()

    @property
    def closed(self) -> bool:
        return self._file.closed

    def write(self, data: bytes, wall_time_s: float | None = None) -> int:
        """Write every whole frame of ``data`` as one record each; return the frames written.

        wall_time_s : the records' timestamp, seconds since the Unix epoch (default: now).
        """
        frames, dropped = split_frames(data)
        self.dropped_bytes += dropped
        return self.write_frames(frames, wall_time_s)

    def write_frames(self, frames: Sequence[bytes], wall_time_s: float | None = None) -> int:
        """``write`` of frames already apart: each item one whole MAVLink frame (as the
        autopilot's encoders return them), written as one record; return how many."""
        if frames:
            t_s = time.time() if wall_time_s is None else wall_time_s
            stamp = _TIMESTAMP.pack(int(t_s * 1e6) & ~LINK_BITS_MASK)
            self._file.write(stamp + stamp.join(frames))  # stamp, frame, stamp, frame, ...
            self.frames_written += len(frames)
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period_s:
            self._file.flush()
            self._last_flush = now
        return len(frames)

    def flush(self) -> None:
        self._file.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
