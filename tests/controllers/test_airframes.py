"""controllers/airframes.py: the catalogue's data, its errors, one parse per file and process."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from controllers import airframes
from controllers.airframes import (
    AIRFRAMES_TOML,
    AirframeDataError,
    UnknownAirframeError,
    airframe_names,
    load_airframe,
)


def test_airframe_catalogue_errors(tmp_path):
    assert "c172x" in airframe_names()
    with pytest.raises(UnknownAirframeError) as info:
        load_airframe("rascal")
    assert "rascal" in str(info.value) and "c172x" in str(info.value)
    bad = tmp_path / "bad.toml"
    bad.write_text(AIRFRAMES_TOML.read_text().replace("bank_limit_deg = 45.0\n", ""))
    with pytest.raises(AirframeDataError, match="bank_limit_deg"):
        load_airframe("c172x", bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("[c172x\n")
    with pytest.raises(AirframeDataError, match="TOML"):
        load_airframe("c172x", broken)


def test_airframe_units_converted_on_load():
    af = load_airframe()
    assert af.bank_limit_rad == pytest.approx(math.radians(45.0))
    assert af.max_rate_frd_rps == pytest.approx(tuple(math.radians(d) for d in (60, 30, 30)))
    assert af.cruise_airspeed_mps == 30.0


def test_a_catalogue_is_parsed_once_and_each_airframe_built_once(tmp_path, monkeypatch):
    path = tmp_path / "airframes.toml"
    path.write_text(AIRFRAMES_TOML.read_text())
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.toml").symlink_to(path)
    parsed = []
    parse = airframes.tomllib.load

    def counting_parse(f):
        parsed.append(f.name)
        return parse(f)

    monkeypatch.setattr(airframes.tomllib, "load", counting_parse)
    a = load_airframe("c172x", path)
    # the same file, spelled four ways: one parse, one Airframe
    assert load_airframe("c172x", str(path)) is a
    assert load_airframe("c172x", tmp_path / "sub" / ".." / "airframes.toml") is a
    assert load_airframe("c172x", tmp_path / "link.toml") is a
    assert airframe_names(path) == ["aerosonde", "c172x"]
    assert len(parsed) == 1
    # an edited copy at another path is read on its own, and the first stays as it was
    edited = tmp_path / "edited.toml"
    edited.write_text(
        path.read_text().replace("cruise_airspeed_mps = 30.0", "cruise_airspeed_mps = 28.0")
    )
    b = load_airframe("c172x", edited)
    assert len(parsed) == 2
    assert b is not a and b.cruise_airspeed_mps == 28.0 and a.cruise_airspeed_mps == 30.0
    assert load_airframe("c172x", edited) is b and load_airframe("c172x", path) is a
    assert len(parsed) == 2


def test_the_shipped_airframe_is_one_object():
    assert load_airframe() is load_airframe("c172x") is load_airframe("c172x", AIRFRAMES_TOML)


def test_an_unknown_name_is_refused_on_every_call(tmp_path):
    path = tmp_path / "airframes.toml"
    path.write_text(AIRFRAMES_TOML.read_text())
    for _ in range(2):
        with pytest.raises(UnknownAirframeError):
            load_airframe("rascal", path)
    assert load_airframe("c172x", path).name == "c172x"


def test_the_catalogue_does_not_import_jsbsim():
    code = (
        "import sys, controllers.airframes, controllers.guidance, "
        "aircraft.properties; sys.exit('jsbsim' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def _edited(tmp_path, old: str, new: str, name: str = "edited.toml"):
    text = AIRFRAMES_TOML.read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    "old, new, what",
    [
        ("bank_max_deg = 40.0", "bank_max_deg = 50.0", "bank_max_deg"),  # past bank_limit_deg 45
        ("load_factor = [0.5, 1.8]", "load_factor = [0.5, 1.2]", "level turn"),
        ("load_factor = [0.5, 1.8]", "load_factor = [0.5]", "load_factor needs"),
        ("flight_path_max_deg = 5.0", "flight_path_max_deg = 20.0", "flight_path_max_deg"),
        ("stall_lift_fraction = 0.7", "stall_lift_fraction = 1.5", "stall_lift_fraction"),
        ("underspeed_band_mps = 4.0", "underspeed_band_mps = 0.0", "underspeed_band_mps"),
        ("speed_kp = 0.10", "speed_kp = -1.0", "speed_kp"),
        ("energy_balance_rad = 1.0", "energy_balance_rad = -1.0", "energy_balance_rad"),
        ("height_gain_per_s = 0.05", "height_gain_per_s = nan", "height_gain_per_s"),
        ("climb_throttle_reserve = 0.1", "climb_throttle_reserve = -0.1", "climb_throttle_reserve"),
        ("[24.0, 0.664], [26.0, 0.636]", "[26.0, 0.664], [24.0, 0.636]", "increasing"),
        ("[24.0, 0.664]", "[24.0, 1.664]", "throttles in"),
        ("stall_airspeed_mps = 22.0", "stall_airspeed_mps = 25.0", "stall airspeed"),
        (
            "max_rate_frd_dps = [45.83662361046586,",
            "max_rate_frd_dps = [90.0,",
            "max_rate_frd_dps",
        ),
    ],
)
def test_bad_guidance_data_is_refused_naming_the_key(tmp_path, old, new, what):
    with pytest.raises(AirframeDataError, match=what) as info:
        load_airframe("c172x", _edited(tmp_path, old, new))
    assert "c172x" in str(info.value)


def test_a_missing_guidance_table_is_named(tmp_path):
    path = _edited(tmp_path, "[c172x.guidance]", "[c172x.guidance_off]")
    with pytest.raises(AirframeDataError, match="'guidance'"):
        load_airframe("c172x", path)


def test_trim_throttle_is_interpolated_and_flat_beyond_the_table():
    g = load_airframe("c172x").guidance
    assert g.trim_throttle_at(30.0) == 0.588  # a node: exactly the table's value
    assert g.trim_throttle_at(25.0) == pytest.approx((0.664 + 0.636) / 2)
    assert g.trim_throttle_at(10.0) == 0.664 and g.trim_throttle_at(60.0) == 0.635


def test_both_airframes_ship_with_their_guidance():
    assert airframe_names() == ["aerosonde", "c172x"]
    small, big = load_airframe("aerosonde"), load_airframe("c172x")
    assert small.guidance.bank_max_rad == pytest.approx(math.radians(45.0))
    assert big.guidance.bank_max_rad == pytest.approx(math.radians(40.0))
    # the Aerosonde turns tighter at its cruise airspeed than the c172x at its own
    assert small.loiter_radius_min_m(small.cruise_airspeed_mps) < 0.6 * big.loiter_radius_min_m(
        big.cruise_airspeed_mps
    )
