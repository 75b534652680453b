"""colour_median: a colour stack's per-pixel median, np.median's rounded to even, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from depthfix.evaluator.metrology.colourmedian import colour_median


@pytest.mark.parametrize("shape", [(1, 4, 5, 3), (2, 3, 3, 3), (7, 10, 11, 3), (40, 6, 9, 3), (8, 5, 5), (901, 3, 4)])
def test_the_median_is_numpys_rounded_half_to_even(rng, shape):
    """Oracle: ``np.median(stack, axis=0).round().astype(np.uint8)``, on wide noise and near one level."""
    wide = rng.integers(0, 256, size=shape).astype(np.uint8)
    near = np.clip(128 + rng.normal(0.0, 1.5, size=shape).round(), 0, 255).astype(np.uint8)  # many ties, many .5
    for stack in (wide, near):
        np.testing.assert_array_equal(colour_median(stack), np.median(stack, axis=0).round().astype(np.uint8))


def test_even_counts_average_the_middle_two_and_round_to_even():
    stack = np.array([[0, 3, 10], [1, 4, 13], [255, 250, 12], [254, 251, 11]], dtype=np.uint8)[:, None, :]
    # middles: (1, 254) -> 127.5 -> 128; (4, 250) -> 127 exactly; (11, 12) -> 11.5 -> 12
    assert colour_median(stack).tolist() == [[128, 127, 12]]
    assert colour_median(stack[:3]).tolist() == [[1, 4, 12]]  # odd: the middle value


def test_a_stack_that_is_not_uint8_frames_is_refused():
    with pytest.raises(ValueError, match="uint8"):
        colour_median(np.zeros((3, 2, 2), dtype=np.uint16))
    with pytest.raises(ValueError, match="m >= 1"):
        colour_median(np.zeros((0, 2, 2), dtype=np.uint8))
