"""aircraft/airframes.py: the catalogue's data, its errors, and one parse per file and process."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from aircraft import airframes
from aircraft.airframes import (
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
    assert airframe_names(path) == ["c172x"]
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
        "import sys, aircraft.airframes, aircraft.properties, aircraft.errors; "
        "sys.exit('jsbsim' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
