"""One ``--speed`` parser for every command, and the launcher and the plant agree on it."""

import math

import pytest

from uam_sitl.contracts.speed import parse_speed
from uam_sitl.orchestration.launcher import StackOptions


@pytest.mark.parametrize("text, factor", [("1", 1.0), ("4", 4.0), ("0.5", 0.5), ("max", math.inf), (" MAX ", math.inf)])
def test_accepted_forms(text, factor):
    assert parse_speed(text) == factor


@pytest.mark.parametrize("text", ["inf", "nan", "0", "-2", "fast", ""])
def test_refused_forms_name_what_is_accepted(text):
    with pytest.raises(ValueError, match="positive number or 'max'"):
        parse_speed(text)


@pytest.mark.parametrize("text", ["inf", "0", "fast"])
def test_the_launcher_refuses_what_the_plant_refuses(text):
    with pytest.raises(ValueError, match="speed"):
        StackOptions(speed=text)


def test_ground_station_without_a_launcher_refuses_spawn(capsys):
    from ground_station.main import main

    assert main(["paper", "--spawn", "--case", "1", "--controller", "ismc", "--no-progress"]) == 2
    assert "--spawn needs the launcher" in capsys.readouterr().err
