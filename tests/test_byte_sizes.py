"""Sizes in settings read as people write them, and refused in one line otherwise."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flywheel.byte_sizes import UNITS, parse_byte_size


@given(st.integers(min_value=0, max_value=10 ** 6), st.sampled_from(sorted(UNITS)), st.sampled_from(["", " "]),
       st.booleans())
def test_a_whole_number_with_any_unit_is_that_many_units(count, unit, space, upper):
    written = f"{count}{space}{unit.upper() if upper else unit}"
    assert parse_byte_size(written) == count * UNITS[unit]


@pytest.mark.parametrize("text, expected", [("1.5GB", 1_500_000_000), ("0.5 MiB", 2 ** 19), (".25kB", 250),
                                            ("  800MB ", 800_000_000)])
def test_fractions_and_spaces(text, expected):
    assert parse_byte_size(text) == expected


@pytest.mark.parametrize("text", ["", "GB", "-1GB", "1 GBs", "1e9", "one GB", "1,5GB", "1 G B"])
def test_what_is_not_a_size_is_refused_with_an_example(text):
    with pytest.raises(ValueError, match="is not a size; write a number of bytes with an optional unit"):
        parse_byte_size(text)
