"""The corners refined from a marker square's edges (evaluator/edgerefine.py): against renders with known
corners, the per-edge loop it replaced, and through each lens model."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from depthfix import load_bundle
from depthfix.aruco import dictionary
from depthfix.capture import read_image
from depthfix.errors import DepthfixError
from depthfix.evaluator.edgerefine import refine_quad
from depthfix.evaluator.markers import detect_markers

# two real D415 colour frames of the published fixtures (MIT, from root-ai/depth-quality: see its README)
ROOTAI_CAPTURES = Path(__file__).resolve().parent / "data" / "rootai-captures"


REFINED_PX = 0.03  # edge-line corners on an ideal area-sampled render (measured 0.006 px)


def test_edge_refinement_removes_the_subpixel_bias(vertical_cylinders_bundle):
    """A marker warped by a known homography at 8x and area-averaged: exact corners are known."""
    b = load_bundle(vertical_cylinders_bundle)
    mid, scale = b.markers[0].id, 8
    src = np.full((1000, 1000), 255, np.uint8)
    src[200:800, 200:800] = cv2.aruco.generateImageMarker(dictionary(b.dictionary), mid, 600)
    src_c = np.array([[199.5, 199.5], [799.5, 199.5], [799.5, 799.5], [199.5, 799.5]], np.float32)
    truth = np.array([[300.2, 100.7], [331.9, 101.3], [331.1, 133.4], [299.6, 132.8]])
    hmat = cv2.getPerspectiveTransform(src_c, ((truth + 0.5) * scale - 0.5).astype(np.float32))
    big = cv2.warpPerspective(src, hmat, (640 * scale, 360 * scale), flags=cv2.INTER_LINEAR, borderValue=255)
    img = cv2.resize(big, (640, 360), interpolation=cv2.INTER_AREA)
    plain = detect_markers(img, b, require=False, refine=False).marker(mid).corners_px
    refined = detect_markers(img, b, require=False).marker(mid).corners_px
    err_plain = np.sqrt(((plain - truth) ** 2).sum(axis=1).mean())
    err_refined = np.sqrt(((refined - truth) ** 2).sum(axis=1).mean())
    assert err_plain > 0.1  # OpenCV's corners are biased inward
    np.testing.assert_allclose(refined, truth, atol=REFINED_PX)
    assert err_refined < err_plain / 5


def _refine_quad_per_edge(gray, quad, cells, iterations=2):
    """The per-edge refinement refine_quad replaced (one remap and a NumPy SVD line fit per edge): the oracle."""
    img = np.asarray(gray, dtype=np.float32)

    def edge_line(a, b, centre, half):
        length = float(np.linalg.norm(b - a))
        d = (b - a) / length
        n = np.array([d[1], -d[0]])
        if np.dot(n, (a + b) / 2 - centre) < 0:
            n = -n
        ts = np.arange(half + 1.5, length - half - 1.5, 0.5)
        if len(ts) < 5:
            return None
        offs = np.arange(-half, half + 1e-9, 0.25)
        base = a + ts[:, None] * d
        mx = (base[:, None, 0] + offs[None, :] * n[0]).astype(np.float32)
        my = (base[:, None, 1] + offs[None, :] * n[1]).astype(np.float32)
        prof = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(float)
        lo, hi = prof[:, :2].mean(axis=1), prof[:, -2:].mean(axis=1)
        ok = (hi - lo) > 10.0
        if ok.sum() < 5:
            return None
        dark = 1.0 - np.clip((prof[ok] - lo[ok, None]) / (hi - lo)[ok, None], 0.0, 1.0)
        pts = base[ok] + (-half + (dark[:, :-1] + dark[:, 1:]).sum(axis=1) * 0.125)[:, None] * n
        for _ in range(3):
            c = pts.mean(axis=0)
            normal = np.linalg.svd(pts - c)[2][1]
            r = (pts - c) @ normal
            keep = np.abs(r) <= max(3.0 * 1.4826 * float(np.median(np.abs(r))), 0.1)
            if keep.all() or keep.sum() < 5:
                break
            pts = pts[keep]
        c = pts.mean(axis=0)
        return c, np.linalg.svd(pts - c)[2][1]

    q0 = np.asarray(quad, dtype=float).reshape(4, 2)
    q = q0.copy()
    for _ in range(iterations):
        side = float(np.mean(np.linalg.norm(np.roll(q, -1, axis=0) - q, axis=1)))
        half = float(np.clip(0.4 * side / cells, 1.0, 4.0))
        lines = [edge_line(q[i], q[(i + 1) % 4], q.mean(axis=0), half) for i in range(4)]
        if any(line is None for line in lines):
            return q0
        out = np.empty_like(q)
        for i in range(4):
            (c1, n1), (c2, n2) = lines[(i - 1) % 4], lines[i]
            a = np.array([n1, n2])
            if abs(np.linalg.det(a)) < 1e-6:
                return q0
            out[i] = np.linalg.solve(a, [n1 @ c1, n2 @ c2])
        if np.any(np.linalg.norm(out - q0, axis=1) > 1.5):
            return q0
        q = out
    return q


SAME_REFINED_PX = 1e-9  # the vectorised refinement against the per-edge loop: the same corners to round-off


@pytest.mark.parametrize("source", ["real-vert_cylinders", "real-angled_plates", "stereo", "gaussian:1"])
def test_vectorised_refinement_equals_the_per_edge_loop(source, bundle_dir, capture_dir, monkeypatch, same_results):
    """The four edges fitted together (closed-form line normals) give the per-edge SVD fits' corners, and
    the full evaluation gives the same result.json."""
    import depthfix.evaluator.markers as markers
    from depthfix.capture import read_capture
    from depthfix.evaluator import evaluate

    name = "angled-plates" if "angled" in source else "vertical-cylinders"
    b = load_bundle(bundle_dir(name))
    if source.startswith("real-"):
        image = read_image(ROOTAI_CAPTURES / source.removeprefix("real-") / "1.png")
    else:
        image = read_capture(capture_dir(name, source)).color
    cells = dictionary(b.dictionary).markerSize + 2
    plain = detect_markers(image, b, refine=False)
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    refined = 0
    for m in plain.markers:
        new = refine_quad(gray, m.corners_px, cells)
        old = _refine_quad_per_edge(gray, m.corners_px, cells)
        np.testing.assert_allclose(new, old, atol=SAME_REFINED_PX, rtol=0)
        refined += bool(np.abs(new - m.corners_px).max() > 1e-3)  # else returned unchanged, by both
    assert refined >= 3
    if source.startswith("real-"):
        return
    now = evaluate(capture_dir(name, source), b).to_json()
    calls = []

    def per_edge_quads(images, quads, cells, iterations=2, *, intrinsics=None, origins=None):
        calls.append(len(quads))  # the pinhole captures here: no lens, whole-frame images
        return np.array([_refine_quad_per_edge(np.asarray(g, np.float32), q, cells, iterations)
                         for g, q in zip(images, quads, strict=True)])

    monkeypatch.setattr(markers, "refine_quads", per_edge_quads)  # what detect_markers calls
    before = evaluate(capture_dir(name, source), b).to_json()
    assert calls and sum(calls) >= 3  # the evaluation went through the per-edge loop
    same_results(now, before)


# A marker of 100 px rendered through a lens at 6x and area-averaged (an ideal camera through each lens). The
# truth is OpenCV's projection of the marker's ideal corners; the image is built with OpenCV's inverse
# (cv2.undistortPoints, cv2.fisheye.undistortPoints), so neither depends on depthfix.lens.
LENS_CASES = {
    "brown_conrady": ((0.08, -0.1, 0.0, 0.0, 0.0), 930.0),  # a mildly barrel colour camera
    "kannala_brandt4": ((0.05, -0.02, 0.003, -0.001), 640.0),  # a wide lens, equidistant fisheye
}
LENS_REFINED_PX = 0.005  # lens-aware edge-line corners against the projected truth, RMS (measured 0.0004, 0.0019 px)
LENS_BIAS_PX = 0.02  # lines fitted in distorted pixels are off by more, RMS (measured 0.027 and 0.33 px)
LENS_GAIN = 10  # and at least this many times the lens-aware error
WINDOW_SAME_PX = 1e-5  # a window with its origin against the whole frame: the ideal quad differs by round-off,
# which moves a few samples across cv2.remap's 1/32 px interpolation steps (measured 2e-6 px)


def _ideal_of(model, coeffs, k, uv):
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    uv = uv.reshape(-1, 1, 2).astype(np.float64)
    if model == "kannala_brandt4":
        return cv2.fisheye.undistortPoints(uv, k, np.array(coeffs), criteria=crit).reshape(-1, 2)
    return cv2.undistortPoints(uv, k, np.array(coeffs), None, None, None, crit).reshape(-1, 2)


def _project(model, coeffs, k, xy):
    p = np.column_stack((xy, np.ones(len(xy)))).reshape(-1, 1, 3)
    if model == "kannala_brandt4":
        out, _ = cv2.fisheye.projectPoints(p, np.zeros(3), np.zeros(3), k, np.array(coeffs))
    else:
        out, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), k, np.array(coeffs))
    return out.reshape(-1, 2)


def _lens_marker_image(bundle, model, coeffs, focal, scale=6):
    """A 1280 x 720 frame, white, with marker 0 of ``bundle`` (100 ideal px, off-centre) seen through the lens."""
    from depthfix.camera import Intrinsics

    intr = Intrinsics(1280, 720, focal, focal, 639.5, 359.5, model=model, coeffs=coeffs)
    k = intr.matrix
    mid = bundle.markers[0].id
    ideal = np.array([[880.0, 470.0], [981.0, 474.0], [977.0, 575.0], [876.0, 571.0]])  # ideal (pinhole) px
    xy = (ideal - [639.5, 359.5]) / focal
    truth = _project(model, coeffs, k, xy)
    lo = np.floor(truth.min(axis=0)).astype(int) - 20
    hi = np.ceil(truth.max(axis=0)).astype(int) + 20
    # hi-res pixel centres of the window, in frame px (pixel-centre convention)
    hx = lo[0] - 0.5 + (np.arange((hi[0] - lo[0]) * scale) + 0.5) / scale
    hy = lo[1] - 0.5 + (np.arange((hi[1] - lo[1]) * scale) + 0.5) / scale
    gu, gv = np.meshgrid(hx, hy)
    ideal_px = _ideal_of(model, coeffs, k, np.column_stack((gu.ravel(), gv.ravel()))) * focal + [639.5, 359.5]
    side = 600
    src = np.full((side + 200, side + 200), 255, np.uint8)
    src[100:100 + side, 100:100 + side] = cv2.aruco.generateImageMarker(dictionary(bundle.dictionary), mid, side)
    src_c = np.array([[99.5, 99.5], [699.5, 99.5], [699.5, 699.5], [99.5, 699.5]])
    hmat = cv2.getPerspectiveTransform(ideal.astype(np.float32), src_c.astype(np.float32))
    s = cv2.perspectiveTransform(ideal_px.reshape(-1, 1, 2), hmat).reshape((*gu.shape, 2)).astype(np.float32)
    big = cv2.remap(src, s[..., 0], s[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
    frame = np.full((720, 1280), 255, np.uint8)
    frame[lo[1]:hi[1], lo[0]:hi[0]] = cv2.resize(big, (hi[0] - lo[0], hi[1] - lo[1]), interpolation=cv2.INTER_AREA)
    return frame, intr, mid, truth


@pytest.mark.parametrize("model", list(LENS_CASES))
def test_edge_refinement_through_the_lens_removes_the_curvature_bias(vertical_cylinders_bundle, model):
    """Under distortion the square's edges are curves: fitted in ideal coordinates, the corners are the truth."""

    b = load_bundle(vertical_cylinders_bundle)
    coeffs, focal = LENS_CASES[model]
    frame, intr, mid, truth = _lens_marker_image(b, model, coeffs, focal)
    through = detect_markers(frame, b, require=False, intrinsics=intr).marker(mid).corners_px
    flat = detect_markers(frame, b, require=False).marker(mid).corners_px
    err_through = float(np.sqrt(((through - truth) ** 2).sum(axis=1).mean()))
    err_flat = float(np.sqrt(((flat - truth) ** 2).sum(axis=1).mean()))
    print(f"\n{model}: corners through the lens {err_through:.4f} px, in distorted pixels {err_flat:.4f} px")
    assert err_through < LENS_REFINED_PX
    np.testing.assert_allclose(through, truth, atol=2 * LENS_REFINED_PX, rtol=0)
    assert err_flat > max(LENS_BIAS_PX, LENS_GAIN * err_through)
    # a window of the frame refined at its place (what MarkerTracker does) gives the frame's corners
    plain = detect_markers(frame, b, require=False, refine=False).marker(mid).corners_px
    u0, v0 = (np.floor(plain.min(axis=0)) - 40).astype(int)
    window = frame[v0:v0 + 200, u0:u0 + 200]
    cells = dictionary(b.dictionary).markerSize + 2
    whole = refine_quad(frame, plain, cells, intrinsics=intr)
    at = np.array([u0, v0], dtype=float)
    part = np.add(refine_quad(window, plain - at, cells, intrinsics=intr, origin=(u0, v0)), at)
    np.testing.assert_allclose(part, whole, atol=WINDOW_SAME_PX, rtol=0)
    np.testing.assert_allclose(whole, through, atol=WINDOW_SAME_PX, rtol=0)


def test_refinement_without_a_lens_is_the_pinhole_one(vertical_cylinders_bundle, capture_dir):
    """Intrinsics without distortion take the pinhole path: the same corners bit for bit."""
    from depthfix.capture import read_capture

    b = load_bundle(vertical_cylinders_bundle)
    cap = read_capture(capture_dir("vertical-cylinders"))
    assert not cap.intrinsics.distorted
    with_k = detect_markers(cap.color, b, intrinsics=cap.intrinsics)
    without = detect_markers(cap.color, b)
    for m in with_k.markers:
        np.testing.assert_array_equal(m.corners_px, without.marker(m.id).corners_px)
    with pytest.raises(DepthfixError, match="intrinsics say 640x360"):
        detect_markers(cap.color, b, intrinsics=cap.intrinsics.__class__(640, 360, 465.0, 465.0, 320.0, 180.0))
