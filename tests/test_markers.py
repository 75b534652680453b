import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from depthfix import load_bundle
from depthfix.aruco import dictionary
from depthfix.capture import read_image
from depthfix.cli import main
from depthfix.errors import DepthfixError
from depthfix.evaluator.markers import detect_markers, search_markers

# two real D415 colour frames of the published fixtures (MIT, from root-ai/depth-quality: see its README)
ROOTAI_CAPTURES = Path(__file__).resolve().parent / "data" / "rootai-captures"

CORNER_PX = 0.05  # detected vs drawn corner, px (edge-refined, on a clean axis-aligned image)


def _sheet(ids, size_px=120, gap_px=60):
    """A white image with markers drawn at known places; returns image and corners (OpenCV order)."""
    d = dictionary("DICT_4X4_1000")
    img = np.full((480, 200 + len(ids) * (size_px + gap_px)), 255, np.uint8)
    corners = {}
    for k, mid in enumerate(ids):
        x0, y0 = 100 + k * (size_px + gap_px), 150
        img[y0:y0 + size_px, x0:x0 + size_px] = cv2.aruco.generateImageMarker(d, mid, size_px)
        e = -0.5  # pixel-centre convention: the square's outer edge
        corners[mid] = np.array([[x0 + e, y0 + e], [x0 + size_px + e, y0 + e],
                                 [x0 + size_px + e, y0 + size_px + e], [x0 + e, y0 + size_px + e]])
    return img, corners


def test_detects_bundle_markers_and_ignores_strays(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    ids = [m.id for m in b.markers]
    img, corners = _sheet([*ids[:3], 7])
    det = detect_markers(img, b)
    assert det.ids == tuple(ids[:3])
    assert det.stray_ids == (7,)
    assert det.missing_ids == (ids[3],)
    for m in det.markers:
        np.testing.assert_allclose(m.corners_px, corners[m.id], atol=CORNER_PX)
    assert any("7" in n for n in det.notes())
    # grayscale and RGB give the same corners
    det_rgb = detect_markers(np.dstack([img] * 3), b)
    np.testing.assert_allclose(det_rgb.markers[0].corners_px, det.markers[0].corners_px, atol=1e-9)


def test_a_search_made_beforehand_is_used_and_one_of_another_image_or_bundle_is_not(vertical_cylinders_bundle):
    # a sequence's read-ahead searches each frame in its own thread; the drawn corners are the oracle
    b = load_bundle(vertical_cylinders_bundle)
    ids = [m.id for m in b.markers]
    img, corners = _sheet([*ids[:3], 7])
    found = search_markers(np.dstack([img] * 3), b)
    assert sorted(found.quads) == sorted(ids[:3]) and found.stray_ids == {7} and found.gray.shape == img.shape
    assert np.array_equal(found.intensity, img.astype(np.float32))  # what the corners are refined on
    assert search_markers(img, b, refine=False).intensity is None  # a windowed search that does not refine
    det = detect_markers(img, b, search=found)
    assert det.ids == tuple(ids[:3]) and det.stray_ids == (7,)
    for m in det.markers:
        np.testing.assert_allclose(m.corners_px, corners[m.id], atol=CORNER_PX)
    # a search of another image size, or for another bundle's markers, is not this image's: searched again
    other, _ = _sheet(ids[1:])
    assert detect_markers(img, b, search=search_markers(other, b)).ids == tuple(ids[:3])
    for wrong in (replace(found, wanted=(1, 2, 3, 4)), replace(found, dictionary="DICT_5X5_100", quads={})):
        assert not wrong.serves(b, img.shape)
        assert detect_markers(img, b, search=wrong).ids == tuple(ids[:3])


def test_too_few_markers_lists_what_was_seen(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    ids = [m.id for m in b.markers]
    img, _ = _sheet(ids[:2])
    with pytest.raises(DepthfixError) as exc:
        detect_markers(img, b)
    text = str(exc.value)
    assert f"marker {ids[2]}" in text and f"marker {ids[3]}" in text
    assert f"saw {ids[0]}, {ids[1]}" in text
    assert "covered" in text


def test_another_fixtures_markers_and_no_markers(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    img, _ = _sheet([1, 2, 3, 4])
    with pytest.raises(DepthfixError, match="another fixture's markers"):
        detect_markers(img, b)
    with pytest.raises(DepthfixError, match="saw no ArUco markers"):
        detect_markers(np.full((480, 640), 200, np.uint8), b)


@pytest.mark.parametrize(("folder", "name"), [("vert_cylinders", "vertical-cylinders"),
                                              ("angled_plates", "angled-plates")])
def test_detect_cli_on_real_frames(folder, name, bundle_dir, capsys):
    image = ROOTAI_CAPTURES / folder / "1.png"
    before = image.read_bytes()
    rc = main(["detect", str(image), "--fixture", str(bundle_dir(name)),
               "--intrinsics", str(ROOTAI_CAPTURES / folder / "camera_matrix.json")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert sorted(m["id"] for m in out["markers"]) == [114, 123, 141, 231]
    assert out["reprojection_rms_px"] < 1.0
    assert 550.0 <= out["distance_mm"] <= 700.0
    assert np.asarray(out["R"]).shape == (3, 3)
    np.testing.assert_allclose(np.asarray(out["R"]) @ np.asarray(out["R"]).T, np.eye(3), atol=1e-9)
    assert image.read_bytes() == before
    # the same frame as grayscale detects the same markers
    gray = cv2.cvtColor(read_image(image), cv2.COLOR_RGB2GRAY)
    det = detect_markers(gray, load_bundle(bundle_dir(name)))
    assert sorted(det.ids) == [114, 123, 141, 231]
