"""PX4's flight modes and their MAVLink encoding (HEARTBEAT.custom_mode, MAV_CMD_DO_SET_MODE).

PX4 packs its mode into the 32-bit custom_mode as ``main_mode << 16 | sub_mode << 24``
(px4_custom_mode.h); ground stations (QGroundControl, MAVProxy, MAVSDK) decode it and show
PX4's names. MAV_CMD_DO_SET_MODE carries base_mode (with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) in
param1, the main mode in param2 and the sub-mode in param3.

Only the modes this autopilot flies are listed; every other PX4 mode is known by number (so a
request for it is refused by name) but not flown.
"""

from __future__ import annotations

import enum

# px4_custom_mode.h
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
MAIN_RATTITUDE = 8
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6
SUB_AUTO_FOLLOW_TARGET = 8
SUB_AUTO_PRECLAND = 9

PX4_MODE_NAMES: dict[tuple[int, int], str] = {
    (MAIN_MANUAL, 0): "MANUAL", (MAIN_ALTCTL, 0): "ALTCTL", (MAIN_POSCTL, 0): "POSCTL",
    (MAIN_AUTO, SUB_AUTO_READY): "AUTO.READY", (MAIN_AUTO, SUB_AUTO_TAKEOFF): "AUTO.TAKEOFF",
    (MAIN_AUTO, SUB_AUTO_LOITER): "AUTO.LOITER", (MAIN_AUTO, SUB_AUTO_MISSION): "AUTO.MISSION",
    (MAIN_AUTO, SUB_AUTO_RTL): "AUTO.RTL", (MAIN_AUTO, SUB_AUTO_LAND): "AUTO.LAND",
    (MAIN_AUTO, SUB_AUTO_FOLLOW_TARGET): "AUTO.FOLLOW_TARGET",
    (MAIN_AUTO, SUB_AUTO_PRECLAND): "AUTO.PRECLAND", (MAIN_ACRO, 0): "ACRO",
    (MAIN_OFFBOARD, 0): "OFFBOARD", (MAIN_STABILIZED, 0): "STABILIZED",
    (MAIN_RATTITUDE, 0): "RATTITUDE",
}


class FlightMode(enum.Enum):
    """The modes this autopilot flies; value = PX4's (main_mode, sub_mode)."""

    POSCTL = (MAIN_POSCTL, 0)
    OFFBOARD = (MAIN_OFFBOARD, 0)
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    LOITER = (MAIN_AUTO, SUB_AUTO_LOITER)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)

    @property
    def px4_name(self) -> str:
        """PX4's name, as ground stations show it ("POSCTL", "AUTO.TAKEOFF", ...)."""
        return PX4_MODE_NAMES[self.value]

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode for this mode."""
        return encode_custom_mode(*self.value)


def encode_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode & 0xFF) << 16 | (sub_mode & 0xFF) << 24


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) from HEARTBEAT.custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(main_mode: int, sub_mode: int = 0) -> str:
    """PX4's name for any (main, sub) pair; unknown pairs as "MAIN/SUB" numbers."""
    if main_mode != MAIN_AUTO:
        sub_mode = 0
    return PX4_MODE_NAMES.get((main_mode, sub_mode), f"{main_mode}/{sub_mode}")


def flight_mode(main_mode: int, sub_mode: int = 0) -> FlightMode | None:
    """The FlightMode for (main, sub), or None when this autopilot does not fly it."""
    if main_mode != MAIN_AUTO:
        sub_mode = 0
    for mode in FlightMode:
        if mode.value == (main_mode, sub_mode):
            return mode
    return None


def parse_mode_name(name: str) -> FlightMode:
    """A FlightMode from a user's name: PX4's ("AUTO.LAND"), its short form ("LAND"), any case.

    Raises ValueError listing the names flown.
    """
    key = name.strip().upper()
    for mode in FlightMode:
        if key in (mode.px4_name, mode.name, mode.px4_name.split(".")[-1]):
            return mode
    if key == "HOLD":
        return FlightMode.LOITER
    if key == "POSITION":
        return FlightMode.POSCTL
    names = ", ".join(m.px4_name for m in FlightMode)
    raise ValueError(f"unknown flight mode {name!r}: this autopilot flies {names}")
