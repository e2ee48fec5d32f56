"""The Rover mode table: the modes the vessel flies are ArduPilot Rover's, by number and name
(Rover's mode.h ``Mode::Number``), and names and numbers map both ways."""

from __future__ import annotations

import pytest

from autopilot.mavlink.modes import ROVER_MODE_NAMES, ROVER_MODE_NUMBERS, Mode, mode_name, mode_number


def test_the_flown_modes_are_rovers():
    assert {m.name: m.value for m in Mode} == {"HOLD": 4, "LOITER": 5, "FOLLOW": 6, "AUTO": 10, "RTL": 11,
                                               "GUIDED": 15}
    assert all(ROVER_MODE_NAMES[m.value] == m.name for m in Mode)


def test_rover_numbers():
    assert (ROVER_MODE_NAMES[0], ROVER_MODE_NAMES[3], ROVER_MODE_NAMES[12], ROVER_MODE_NAMES[16]) == (
        "MANUAL", "STEERING", "SMART_RTL", "INITIALISING")
    assert all(ROVER_MODE_NUMBERS[name] == number for number, name in ROVER_MODE_NAMES.items())


def test_names_and_numbers():
    assert (mode_name(6), mode_name(2), mode_name(None)) == ("FOLLOW", "MODE(2)", "-")
    assert mode_number("AUTO") == Mode.AUTO
    with pytest.raises(ValueError, match="unknown Rover mode 'CRUISE'"):
        mode_number("CRUISE")
