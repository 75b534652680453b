"""Shared parameters and --set overrides."""

from __future__ import annotations

import pytest

from depthfix.errors import DepthfixError
from depthfix.generator.params import FixtureParams, parse_value, split_overrides


def test_defaults_are_the_published_ones():
    p = FixtureParams()
    assert (p.plate_width_mm, p.plate_height_mm, p.plate_thickness_mm) == (173.6, 101.6, 6.35)
    assert (p.window_width_mm, p.hole_diameter_mm, p.hole_offset_x_mm) == (82.55, 3.0, 44.775)
    assert p.marker_ids == (231, 123, 114, 141) and p.marker_size_mm == 20.0
    assert p.marker_centers_mm[0] == (-68.8, 31.28)
    assert p.pattern_front_z_mm == pytest.approx(9.35)


def test_set_accepts_names_with_or_without_the_unit_suffix():
    p, pattern = split_overrides(["marker_size=30", "kerf_mm=0.15", "radii_mm=1,2"], {"radii_mm": [1.0]},
                                 FixtureParams())
    assert p.marker_size_mm == 30.0 and p.kerf_mm == 0.15
    assert pattern == {"radii_mm": [1.0, 2.0]}
    p, _ = split_overrides(["marker_ids=[1, 2, 3, 4]", "marker_dictionary=DICT_5X5_100"], {}, FixtureParams())
    assert p.marker_ids == (1, 2, 3, 4) and p.marker_dictionary == "DICT_5X5_100"


@pytest.mark.parametrize(("pair", "message"), [
    ("marker_size", "must look like name=value"),
    ("marker_size=big", "expected a float"),
    ("marker_ids=1.5,2,3,4", "expected a comma-separated list of int"),
    ("marker_size=nan", "expected a float"),
    ("marker_ids=1,x", "expected a comma-separated list"),
    ("colour=red", "unknown parameter 'colour'"),
])
def test_malformed_overrides_name_the_parameter(pair, message):
    with pytest.raises(DepthfixError) as info:
        split_overrides([pair], {}, FixtureParams())
    assert message in str(info.value)


def test_unknown_parameter_lists_the_known_ones():
    with pytest.raises(DepthfixError) as info:
        split_overrides(["colour=red"], {"radii_mm": [1.0]}, FixtureParams())
    assert "marker_size_mm" in str(info.value) and "radii_mm" in str(info.value)


def test_parse_value_follows_the_default_type():
    assert parse_value("n", "3", 1) == 3
    assert parse_value("f", "on", False) is True
    assert parse_value("v", "1.5,2", (1.0,)) == (1.5, 2.0)
