"""Refine a marker's corners from the four outer edges of its black square.

OpenCV's subpixel corners (``cornerSubPix`` on the square's outer corners) are
biased toward the marker's inside: 0.26 px RMS on an ideal area-sampled
render, 0.5 px on our simulated captures, which is 0.3 mm at 610 mm. So each
corner is refined from the square's four outer edges: along each edge,
profiles across it give the edge's position (the integral of the normalised
dark-to-bright transition, which is exact for an area-sampled or symmetrically
blurred step), a robust line is fitted through them, and adjacent lines are
intersected. On the same ideal render this leaves 0.006 px.

Through a distorting lens the square's edges are straight only in ideal
(undistorted) image coordinates. Given the camera's
:class:`~depthfix.camera.Intrinsics` with a lens that moves pixels, the edges
are located and fitted there: the quad is undistorted
(:meth:`~depthfix.camera.Intrinsics.undistort`, pixels of the pinhole camera
with the same K), every profile sample is mapped back through the lens
(:meth:`~depthfix.camera.Intrinsics.project_normalized`) so the image is read
along the curve the straight edge becomes, and the intersections are projected
back: the corners stay observed (distorted) pixels, as every caller expects.
Without a lens model the refinement is the pinhole one, bit for bit.

:func:`depthfix.evaluator.markers.detect_markers` refines every marker it finds
with :func:`refine_quads`; :class:`depthfix.evaluator.tracking.MarkerTracker`
refines its windows with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from depthfix.camera import Intrinsics

__all__ = ["refine_quad", "refine_quads"]


_EDGE_MIN_CONTRAST_DN = 10.0
_EDGE_STEP_PX = 0.25
_REFINE_MAX_SHIFT_PX = 1.5


def _normals(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(E, 2) unit normals of the total-least-squares lines through the centred points ``x`` where ``w``.

    The eigenvector of each 2 x 2 scatter matrix for its smaller eigenvalue (what
    ``np.linalg.svd(x)[2][1]`` gives, up to sign), in closed form.
    """
    xw = x * w[..., None]
    sxx = np.einsum("et,et->e", xw[..., 0], x[..., 0])
    syy = np.einsum("et,et->e", xw[..., 1], x[..., 1])
    sxy = np.einsum("et,et->e", xw[..., 0], x[..., 1])
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # the lines' directions
    return np.column_stack((-np.sin(theta), np.cos(theta)))


def _medians(values: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(E,) median of each row's values where ``w`` (as ``np.median``: the mean of the middle two when even)."""
    n = w.sum(axis=1)
    s = np.sort(np.where(w, values, np.inf), axis=1)
    rows = np.arange(len(s))
    hi = s[rows, n // 2]
    lo = s[rows, np.maximum(n - 1, 0) // 2]
    return np.where(n % 2 == 1, hi, (lo + hi) / 2.0)


@dataclass(frozen=True)
class _Lens:
    """The map between the pixels of M images (frames or windows of one) and the ideal pixels of their camera.

    ``origins`` (M, 2) px is where each image's pixel (0, 0) is in the frame
    the intrinsics describe. Ideal pixels are those of the pinhole camera with
    the same K (:meth:`Intrinsics.undistort`).
    """

    intrinsics: Intrinsics
    origins: np.ndarray

    def to_ideal(self, quads: np.ndarray) -> np.ndarray:
        """(M, 4, 2) image px to ideal px (NaN where the lens has no inverse)."""
        uv = (quads + self.origins[:, None, :]).reshape(-1, 2)
        return self.intrinsics.undistort(uv).reshape(quads.shape)

    def to_image(self, u: np.ndarray, v: np.ndarray, quad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ideal px ``u, v`` (first axis: rows ``quad`` of the M quads) to image px (NaN past the lens's fold)."""
        k = self.intrinsics
        xy = np.column_stack((((u - k.ppx) / k.fx).ravel(), ((v - k.ppy) / k.fy).ravel()))
        uv = k.project_normalized(xy)
        o = np.broadcast_to(self.origins[quad].reshape(len(quad), *([1] * (u.ndim - 1)), 2), (*u.shape, 2))
        return uv[:, 0].reshape(u.shape) - o[..., 0], uv[:, 1].reshape(u.shape) - o[..., 1]


def _profiles_through(lens: _Lens, base: np.ndarray, n: np.ndarray, half: np.ndarray, grid: np.ndarray,
                      m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image px of the profile samples ``base + grid * n`` (ideal px), and which profiles the lens maps.

    Each profile is a straight segment of ``2 half`` ideal px; its image is
    interpolated by the parabola through the images of its ends and its middle:
    for the lenses of real cameras it differs from mapping every sample by less
    than the float32 resolution of the sample map (6e-5 px at 1000 px), at a
    fifth of the cost.

    Returns
    -------
    mx, my : (E, T, O) float32, px
    inside : (E, T) bool
        Every point of the profile has an image (the lens does not fold there).
    """
    ends = (half[:, None, None] * n[:, None, :]) * np.array([-1.0, 0.0, 1.0])[:, None, None, None]  # (3, E, 1, 2)
    pts = base[None] + ends  # (3, E, T, 2)
    u, v = lens.to_image(pts[..., 0].transpose(1, 0, 2), pts[..., 1].transpose(1, 0, 2),
                         np.repeat(np.arange(m), 4))  # (E, 3, T)
    inside = np.isfinite(u).all(axis=1) & np.isfinite(v).all(axis=1)
    s = (grid / half[:, None])[:, None, :]  # (E, 1, O), -1 to 1

    def curve(w: np.ndarray) -> np.ndarray:
        w0, w1, w2 = (np.where(inside, w[:, k], -1e6)[..., None] for k in range(3))
        return (w1 + s * (w2 - w0) / 2 + s * s * (w2 - 2 * w1 + w0) / 2).astype(np.float32)

    return curve(u), curve(v), inside


def _edge_lines(images: list[np.ndarray], quads: np.ndarray, half_px: np.ndarray,
                lens: _Lens | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust lines through the four dark-to-bright edges of each of M quads, all fitted together.

    Edge ``i`` runs from corner ``i`` to corner ``i + 1``. Along each, profiles
    across the edge (``half_px`` either side, every 0.25 px, every 0.5 px along
    it) locate the transition; a line is fitted through the positions, and
    points beyond 3 robust sigmas (at least 0.1 px) are dropped, up to three
    times. Each quad's edges are sampled with one ``cv2.remap`` of its image.
    With ``lens``, ``quads`` and the lines are in ideal pixels and each sample
    is read where the lens puts it (profiles with a sample past the lens's
    fold are not used).

    Returns
    -------
    points, normals : (M, 4, 2) float
        A point on each edge's line and its unit normal.
    ok : (M,) bool
        False for a quad with an edge of fewer than 5 usable profiles.
    """
    m = len(quads)
    a, b = quads, np.roll(quads, -1, axis=1)
    length = np.linalg.norm(b - a, axis=2)
    d = (b - a) / length[..., None]
    n = np.stack((d[..., 1], -d[..., 0]), axis=-1)
    outward = np.einsum("mij,mij->mi", n, (a + b) / 2 - quads.mean(axis=1)[:, None, :]) >= 0
    n = np.where(outward[..., None], n, -n).reshape(-1, 2)  # toward the white quiet zone; edges flattened
    a, d = a.reshape(-1, 2), d.reshape(-1, 2)
    half = np.repeat(half_px, 4)
    ts = [np.arange(h + 1.5, float(ln) - h - 1.5, 0.5) for h, ln in zip(half, length.ravel(), strict=True)]
    counts = np.array([len(t) for t in ts])
    ok = counts.reshape(m, 4).min(axis=1) >= 5
    valid = np.arange(max(counts.max(), 1))[None, :] < counts[:, None]  # (E, T)
    t = np.zeros(valid.shape)
    t[valid] = np.concatenate(ts)
    offs = [np.arange(-h, h + 1e-9, _EDGE_STEP_PX) for h in half_px]
    width = np.repeat([len(o) for o in offs], 4)  # samples across each edge
    grid = np.array([np.pad(o, (0, max(map(len, offs)) - len(o)), mode="edge") for o in offs])
    grid = np.repeat(grid, 4, axis=0)  # (E, O), padded with each quad's last offset
    base = a[:, None, :] + t[..., None] * d[:, None, :]  # (E, T, 2)
    if lens is None:
        mx = (base[..., None, 0] + grid[:, None, :] * n[:, None, None, 0]).astype(np.float32)
        my = (base[..., None, 1] + grid[:, None, :] * n[:, None, None, 1]).astype(np.float32)
    else:
        mx, my, inside = _profiles_through(lens, base, n, half, grid, m)
        valid &= inside
    e, tt, oo = mx.shape
    prof = np.empty((e, tt, oo))
    for k, img in enumerate(images):
        rows = slice(4 * k, 4 * k + 4)
        prof[rows] = cv2.remap(img, mx[rows].reshape(4 * tt, oo), my[rows].reshape(4 * tt, oo), cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE).reshape(4, tt, oo)
    edges = np.arange(e)
    lo = prof[..., :2].mean(axis=2)
    hi = (prof[edges, :, width - 2] + prof[edges, :, width - 1]) / 2.0
    contrast = hi - lo
    w = valid & (contrast > _EDGE_MIN_CONTRAST_DN)
    ok &= w.sum(axis=1).reshape(m, 4).min(axis=1) >= 5
    span = np.where(w, contrast, 1.0)
    dark = 1.0 - np.clip((prof - lo[..., None]) / span[..., None], 0.0, 1.0)
    pairs = (dark[..., :-1] + dark[..., 1:]) * (np.arange(oo - 1)[None, :] < (width - 1)[:, None])[:, None, :]
    edge = -half[:, None] + pairs.sum(axis=2) * (_EDGE_STEP_PX / 2)
    pts = base + edge[..., None] * n[:, None, :]  # (E, T, 2); meaningful where w
    active = np.ones(e, dtype=bool)
    for _ in range(3):
        c = (pts * w[..., None]).sum(axis=1) / np.maximum(w.sum(axis=1), 1)[:, None]
        x = pts - c[:, None, :]
        normal = _normals(x, w)
        r = np.abs(np.einsum("etk,ek->et", x, normal))
        limit = np.maximum(3.0 * 1.4826 * _medians(r, w), 0.1)
        keep = w & (r <= limit[:, None])
        kept = keep.sum(axis=1)
        change = active & (kept < w.sum(axis=1)) & (kept >= 5)
        if not change.any():
            break
        w = np.where(change[:, None], keep, w)
        active = change
    c = (pts * w[..., None]).sum(axis=1) / np.maximum(w.sum(axis=1), 1)[:, None]
    return c.reshape(m, 4, 2), _normals(pts - c[:, None, :], w).reshape(m, 4, 2), ok


def refine_quads(images: list[np.ndarray], quads: list[np.ndarray], cells: int, iterations: int = 2, *,
                 intrinsics: Intrinsics | None = None, origins: np.ndarray | None = None) -> np.ndarray:
    """Refine several markers' corners at once (see :func:`refine_quad`).

    Parameters
    ----------
    images : list of (h, w) uint8 or float32
        The image each quad was found in (the same image, or a window per
        quad); a float32 image is used as it is.
    quads : list of (4, 2) float, px
    cells : int
    iterations : int
    intrinsics : Intrinsics, optional
        The camera of the frame; with a lens that moves pixels the edges are
        fitted in ideal (undistorted) coordinates (see the module docstring).
    origins : (M, 2) float, px, optional
        Where each image's pixel (0, 0) is in that frame (a window's top-left
        corner); zeros by default.

    Returns
    -------
    (M, 4, 2) float, px
        Each quad refined, or unchanged when one of its edges has too little
        contrast or a corner would move more than 1.5 px.
    """
    floats: dict[int, np.ndarray] = {}
    imgs = [floats.setdefault(id(g), g if g.dtype == np.float32 else np.asarray(g, dtype=np.float32))
            for g in images]
    q0 = np.asarray(quads, dtype=float).reshape(-1, 4, 2)
    lens = None
    if intrinsics is not None and intrinsics.distorted:
        at = np.zeros((len(q0), 2)) if origins is None else np.asarray(origins, dtype=float).reshape(len(q0), 2)
        lens = _Lens(intrinsics, at)
    start = q0 if lens is None else lens.to_ideal(q0)  # where the lines are fitted
    q = start.copy()
    alive = np.isfinite(start).all(axis=(1, 2))
    done = np.zeros(len(q0), dtype=bool)
    for _ in range(iterations):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        qi = q[idx]
        side = np.mean(np.linalg.norm(np.roll(qi, -1, axis=1) - qi, axis=2), axis=1)
        half = np.clip(0.4 * side / cells, 1.0, 4.0)  # stays inside the border cell
        c, nrm, ok = _edge_lines([imgs[i] for i in idx], qi, half,
                                 None if lens is None else _Lens(lens.intrinsics, lens.origins[idx]))
        # corner i is where edge i - 1 (into it) meets edge i (out of it)
        n1, n2 = np.roll(nrm, 1, axis=1), nrm
        det = n1[..., 0] * n2[..., 1] - n1[..., 1] * n2[..., 0]
        ok &= np.all(np.abs(det) >= 1e-6, axis=1)
        det = np.where(np.abs(det) >= 1e-6, det, 1.0)
        r1 = np.einsum("mij,mij->mi", n1, np.roll(c, 1, axis=1))
        r2 = np.einsum("mij,mij->mi", n2, c)
        out = np.stack(((r1 * n2[..., 1] - r2 * n1[..., 1]) / det, (n1[..., 0] * r2 - n2[..., 0] * r1) / det), axis=-1)
        ok &= np.all(np.linalg.norm(out - start[idx], axis=2) <= _REFINE_MAX_SHIFT_PX, axis=1)
        q[idx[ok]] = out[ok]
        q[idx[~ok]] = start[idx[~ok]]
        alive[idx[~ok]] = False
        done[idx] = ok
    if lens is None:
        return q
    refined = q0.copy()
    if done.any():
        k = np.flatnonzero(done)
        u, v = lens.to_image(q[k, :, 0], q[k, :, 1], k)
        back = np.stack((u, v), axis=-1)
        good = np.isfinite(back).all(axis=(1, 2))
        refined[k[good]] = back[good]
    return refined


def refine_quad(gray: np.ndarray, quad: np.ndarray, cells: int, iterations: int = 2, *,
                intrinsics: Intrinsics | None = None, origin: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Refine a marker's corners from its four outer edges (see the module docstring).

    Parameters
    ----------
    gray : (h, w) uint8 or float32
        The image (or the window of it) the quad was found in; a float32
        image is used as it is (convert once for several markers).
    quad : (4, 2) float, px
        Initial corners (OpenCV order, pixel-centre convention).
    cells : int
        Cells across the black square including its border (marker bits + 2).
    iterations : int
        Rounds of re-sampling at the refined corners.
    intrinsics : Intrinsics, optional
        The camera; with a lens that moves pixels the edges are fitted in
        ideal coordinates and the corners mapped back through the lens.
    origin : (float, float), px
        Where ``gray``'s pixel (0, 0) is in the camera's frame.

    Returns
    -------
    (4, 2) float, px
        Refined corners, or ``quad`` unchanged when an edge has too little
        contrast or a corner would move more than 1.5 px.

    Examples
    --------
    A black square over pixels 30 to 69: its outer corners are at 29.5 and
    69.5 (pixel-centre convention), found from a start up to 0.7 px off:

    >>> img = np.full((100, 100), 255, np.uint8)
    >>> img[30:70, 30:70] = 0
    >>> start = np.array([[29.9, 29.2], [69.1, 29.8], [69.8, 69.9], [29.3, 69.4]])
    >>> truth = np.array([[29.5, 29.5], [69.5, 29.5], [69.5, 69.5], [29.5, 69.5]])
    >>> bool(np.abs(refine_quad(img, start, cells=6) - truth).max() < 1e-4)
    True
    """
    return refine_quads([gray], [quad], cells, iterations, intrinsics=intrinsics, origins=np.array([origin]))[0]
