"""aircraft/properties.py: the unit factors and the property catalogue, without JSBSim."""

from __future__ import annotations

import pytest

from aircraft.properties import (
    KGM3_PER_SLUGFT3,
    M_PER_FT,
    MPS_PER_KT,
    N_PER_LBF,
    PA_PER_PSF,
    PROPERTIES,
)


def test_unit_factors_closed_form():
    # international foot and knot, and the derived units from them (pound-force from the pound)
    assert M_PER_FT == 0.3048
    assert MPS_PER_KT == pytest.approx(1852.0 / 3600.0, rel=1e-15)
    lbm_kg, g = 0.45359237, 9.80665
    assert N_PER_LBF == pytest.approx(lbm_kg * g, rel=1e-12)
    assert PA_PER_PSF == pytest.approx(lbm_kg * g / M_PER_FT**2, rel=1e-12)
    slug_kg = lbm_kg * g / M_PER_FT  # 1 lbf / (1 ft/s^2)
    assert KGM3_PER_SLUGFT3 == pytest.approx(slug_kg / M_PER_FT**3, rel=1e-12)


def test_catalogue_is_consistent():
    paths = [p.path for p in PROPERTIES.values()]
    assert len(paths) == len(set(paths)), "one SI name per JSBSim property"
    for key, prop in PROPERTIES.items():
        assert prop.to_si > 0.0, key
        if prop.unit == "ft" or prop.unit == "ft/s":
            assert prop.to_si == M_PER_FT, key
