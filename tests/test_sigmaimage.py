"""A sequence's temporal sigma written twice: 16-bit data in µm, and a colour picture with a colour bar (issue 20)."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from depthfix.evaluator import sigmaimage
from depthfix.images import write_png

# matplotlib's viridis at 0 and 1 (its published table) and the no-value grey, as 8-bit RGB
VIRIDIS_LOW = (68, 1, 84)
VIRIDIS_HIGH = (253, 231, 37)
GREY = (176, 176, 176)
COLOUR_TOL = 3  # 8-bit rounding and antialiasing at the image's edges


def _planted(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(sigma mm, its µm) on a 60 x 90 map: whole micrometres 0 to 3000, a NaN block, one value beyond 16 bits."""
    um = rng.integers(0, 3001, size=(60, 90)).astype(np.int64)
    mm = um / 1000.0
    mm[10:20, 30:50] = np.nan
    um[10:20, 30:50] = 65535
    mm[0, 0], um[0, 0] = 123.456, 65534  # 123 456 µm does not fit: clipped below the no-value code
    return mm, um


def test_the_data_file_decodes_bit_exact_to_the_map_in_micrometres(tmp_path, rng):
    """Oracle: the planted whole micrometres, decoded by OpenCV (not depthfix's reader)."""
    mm, um = _planted(rng)
    write_png(tmp_path / sigmaimage.SIGMA_FILE, sigmaimage.sigma_um(mm))
    got = cv2.imread(str(tmp_path / "temporal_sigma_um.png"), cv2.IMREAD_UNCHANGED)
    assert got.dtype == np.uint16 and got.shape == mm.shape
    np.testing.assert_array_equal(got, um)
    assert sigmaimage.SIGMA_NONE == 65535 and (got[10:20, 30:50] == 65535).all()
    # the file names are a contract with every reader of older results
    assert (sigmaimage.SIGMA_FILE, sigmaimage.SIGMA_PICTURE) == ("temporal_sigma_um.png", "temporal_sigma.png")


def test_the_picture_is_colour_with_a_bar_and_grey_where_there_is_no_value(rng):
    """An 8-bit colour image with viridis' two ends (map and bar) and grey where there is no value."""
    mm, _ = _planted(rng)
    png = sigmaimage.sigma_picture_png(mm)
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert bgr is not None and bgr.dtype == np.uint8 and bgr.shape[2] == 3
    rgb = bgr[..., ::-1].reshape(-1, 3).astype(int)

    def present(colour: tuple[int, int, int]) -> int:
        return int(np.count_nonzero(np.abs(rgb - np.array(colour)).max(axis=1) <= COLOUR_TOL))

    assert present(VIRIDIS_LOW) > 0 and present(VIRIDIS_HIGH) > 0  # both ends, on the map and on the bar
    assert present(GREY) > 100  # the 10 x 20 no-value block, magnified
    assert sigmaimage.sigma_picture_png(mm) == png  # same input, same bytes


@pytest.mark.slow
def test_the_report_reads_the_new_file_and_an_older_results_sigma_alike(gaussian_sequence, tmp_path):
    """A result of depthfix before issue 20 kept the 16-bit data in temporal_sigma.png; both read to the same µm map.

    Oracle: the data file decoded by OpenCV, placed at the rectangle result.json names.
    """
    from depthfix.campaign.evidence import load_capture_report

    _, out = gaussian_sequence
    new = tmp_path / "new"
    shutil.copytree(out, new)
    data = json.loads((new / "result.json").read_text(encoding="utf-8"))
    u0, v0, u1, v1 = data["sequence"]["sigma_map"]["rect_px"]
    raw = cv2.imread(str(new / "temporal_sigma_um.png"), cv2.IMREAD_UNCHANGED)
    got = load_capture_report(new).sigma_mm
    expected = np.where(raw == 65535, np.nan, raw / 1000.0)
    np.testing.assert_array_equal(got[v0:v1, u0:u1], expected)
    assert np.isnan(np.delete(got, np.s_[v0:v1], axis=0)).all()
    old = tmp_path / "old"  # the layout an older depthfix wrote
    shutil.copytree(out, old)
    (old / "temporal_sigma_um.png").replace(old / "temporal_sigma.png")
    data["sequence"]["sigma_map"] = {k: v for k, v in data["sequence"]["sigma_map"].items() if k != "picture"}
    data["sequence"]["sigma_map"]["file"] = "temporal_sigma.png"
    (old / "result.json").write_text(json.dumps(data), encoding="utf-8")
    np.testing.assert_array_equal(load_capture_report(old).sigma_mm, got)
