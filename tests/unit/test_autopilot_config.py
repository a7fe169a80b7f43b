"""AutopilotConfig from TOML ``[autopilot]``: defaults, overrides, nested home, clear errors."""

import pytest

from autopilot.config import AutopilotConfig, load_autopilot_config
from uam_sitl.contracts.config import ConfigError
from uam_sitl.contracts.geo import DEFAULT_HOME


def test_defaults_without_a_file():
    cfg = load_autopilot_config(None)
    assert cfg == AutopilotConfig()
    assert cfg.home == DEFAULT_HOME
    assert cfg.offboard_max_gap_us == 500_000  # 2 Hz


def test_section_overrides_and_nested_home(tmp_path):
    f = tmp_path / "stack.toml"
    f.write_text("[sim]\nstep_us = 10000\n[autopilot]\noffboard_min_rate_hz = 5.0\nland_speed_mps = 0.5\n"
                 "[autopilot.home]\nlat_deg = 10.0\nlon_deg = 20.0\nalt_m = 5.0\n")
    cfg = load_autopilot_config(f)
    assert cfg.offboard_max_gap_us == 200_000 and cfg.land_speed_mps == 0.5
    assert (cfg.home.lat_deg, cfg.home.lon_deg, cfg.home.alt_m) == (10.0, 20.0, 5.0)


@pytest.mark.parametrize("body, where", [
    ("[autopilot]\nno_such_key = 1\n", "no_such_key"),
    ("[autopilot]\nland_speed_mps = 'fast'\n", "land_speed_mps"),
    ("[autopilot]\nland_speed_mps = -1.0\n", "land_speed_mps"),
    ("[autopilot.home]\nlat_deg = 95.0\n", "latitude"),
])
def test_bad_values_name_the_file_and_key(tmp_path, body, where):
    f = tmp_path / "bad.toml"
    f.write_text(body)
    with pytest.raises(ConfigError) as err:
        load_autopilot_config(f)
    assert where in str(err.value) and "bad.toml" in str(err.value)
