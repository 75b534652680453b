"""Intrinsics and the lens: loading, validation, projection, rays and deprojection.

Pixels follow OpenCV's convention: integer coordinates are pixel centres, so
pixel ``(u, v)`` covers ``[u - 0.5, u + 0.5) x [v - 0.5, v + 0.5)``. The camera
frame is OpenCV's: x right, y down, z forward. Depth images hold z, not range.

Lens distortion (:mod:`depthfix.lens`) is applied everywhere or refused:
:meth:`Intrinsics.project` distorts, :meth:`Intrinsics.rays`,
:meth:`Intrinsics.undistort` and :meth:`Intrinsics.deproject` undistort, and a
model name that is not supported is an error. :meth:`Intrinsics.rays` is the
one function that turns pixels into camera rays.

>>> k = Intrinsics(width=640, height=480, fx=600.0, fy=600.0, ppx=319.5, ppy=239.5,
...                model="brown_conrady", coeffs=(0.1, -0.05, 0.0, 0.0, 0.0))
>>> uv = k.project(np.array([[100.0, -50.0, 500.0]]))
>>> (k.rays(uv) * 500.0).round(9).tolist()
[[100.0, -50.0, 500.0]]
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bounds import check_int, check_number
from depthfix.errors import DepthfixError, ParameterError
from depthfix.jsonio import read_object
from depthfix.lens import LensModel, find_lens_model

__all__ = ["MAX_IMAGE_SIDE_PX", "Intrinsics", "load_intrinsics"]

MAX_IMAGE_SIDE_PX = 100_000
_FOCAL_RANGE_PX = (1.0, 1e6)
_MAX_ABS_COEFF = 1e6
_REQUIRED = ("fx", "fy", "ppx", "ppy")
_FIELDS = ("width", "height", "fx", "fy", "ppx", "ppy", "depth_scale", "model", "coeffs", "baseline_mm",
           "stereo_focal_px")
_BASELINE_RANGE_MM = (0.0, 10_000.0)


def _problems(intr: Intrinsics) -> tuple[list[str], LensModel | None, tuple[float, ...]]:
    """Every problem of the fields at once, the lens model and the validated coefficients."""
    problems: list[str] = []

    def check(fn: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ParameterError as exc:
            problems.append(exc.message)
            return None

    size = {name: check(check_int, name, getattr(intr, name), low=1, high=MAX_IMAGE_SIDE_PX)
            for name in ("width", "height")}
    for name in ("fx", "fy"):
        check(check_number, name, getattr(intr, name), low=_FOCAL_RANGE_PX[0], high=_FOCAL_RANGE_PX[1])
    for name, side in (("ppx", "width"), ("ppy", "height")):
        high = None if size[side] is None else float(size[side]) - 0.5
        check(check_number, name, getattr(intr, name), low=-0.5, high=high)
    check(check_number, "depth_scale", intr.depth_scale, low=0.0, high=1.0, low_open=True, high_open=True)
    if intr.baseline_mm is not None:
        check(check_number, "baseline_mm", intr.baseline_mm, low=_BASELINE_RANGE_MM[0], high=_BASELINE_RANGE_MM[1],
              low_open=True)
    if intr.stereo_focal_px is not None:
        check(check_number, "stereo_focal_px", intr.stereo_focal_px, low=_FOCAL_RANGE_PX[0], high=_FOCAL_RANGE_PX[1])
        if intr.baseline_mm is None:
            problems.append("stereo_focal_px is given without baseline_mm; give both (the stereo pair's baseline, "
                            "mm, and its rectified focal length, px) or neither")
    model = None
    try:
        model = find_lens_model(intr.model)
    except DepthfixError as exc:
        problems.append(f"{exc.message} ({exc.hint})")
    coeffs: list[float] = []
    raw = intr.coeffs
    if isinstance(raw, str) or not isinstance(raw, tuple | list | np.ndarray):
        problems.append(f"coeffs = {raw!r} must be a list of numbers")
        raw = ()
    for i, c in enumerate(raw):
        v = check(check_number, f"coeffs[{i}]", c, low=-_MAX_ABS_COEFF, high=_MAX_ABS_COEFF)
        coeffs.append(0.0 if v is None else v)
    if model is not None and len(coeffs) == len(raw):
        if model.is_identity:
            if any(coeffs):
                problems.append(f"model {intr.model!r} has non-zero coeffs {list(coeffs)}; name the lens model "
                                "they belong to (e.g. brown_conrady) or set them to 0")
            coeffs = [0.0] * 5
        elif len(coeffs) not in model.coefficient_counts:
            counts = " or ".join(map(str, model.coefficient_counts))
            problems.append(f"model {model.name} takes {counts} coeffs, got {len(coeffs)}")
        elif model.name == "kannala_brandt4" and len(coeffs) == 5:
            if coeffs[4] != 0:
                problems.append(f"model kannala_brandt4 takes 4 coeffs; a fifth must be 0, got {coeffs[4]:g}")
            coeffs = coeffs[:4]
    return problems, model, tuple(coeffs)


@dataclass(frozen=True)
class Intrinsics:
    """A camera's intrinsics and lens, with the depth image's scale.

    Attributes
    ----------
    width, height : int
        Image size, pixels.
    fx, fy : float
        Focal lengths, pixels.
    ppx, ppy : float
        Principal point, pixels (OpenCV pixel-centre convention).
    depth_scale : float
        Metres per depth-image unit (RealSense: 0.001; our simulator: 0.0001).
    model : str
        Lens distortion model (:data:`depthfix.lens.LENS_MODELS`; pyrealsense2
        names, ROS aliases accepted and stored under the canonical name).
    coeffs : tuple of float
        Its coefficients, in the model's order (OpenCV's for ``brown_conrady``).
    baseline_mm : float or None, mm
        Stereo cameras: the baseline of the stereo pair the depth comes from
        (the DQT's subpixel RMS needs it); ``None`` when unknown or not stereo.
    stereo_focal_px : float or None, px
        Stereo cameras: the rectified focal length of that pair. Depth aligned
        to colour carries the colour camera's ``fx``, which differs (930 against
        1005 px on a D415); ``None`` means unknown (``fx`` is used then).

    Raises
    ------
    DepthfixError
        Listing every field that is not a finite number in its range, an
        unknown model, or a coefficient count the model does not take.
    """

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    depth_scale: float = 0.001
    model: str = "none"
    coeffs: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))
    baseline_mm: float | None = None
    stereo_focal_px: float | None = None

    def __post_init__(self) -> None:
        problems, model, coeffs = _problems(self)
        if problems:
            raise DepthfixError("invalid intrinsics", problems=problems,
                                hint="check the intrinsics file; sizes and focal lengths are in pixels")
        assert model is not None
        for name in ("width", "height"):
            object.__setattr__(self, name, int(getattr(self, name)))
        for name in ("fx", "fy", "ppx", "ppy", "depth_scale"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("baseline_mm", "stereo_focal_px"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "model", model.name)
        object.__setattr__(self, "coeffs", coeffs)

    @property
    def lens(self) -> LensModel:
        """The lens distortion model."""
        return find_lens_model(self.model)

    @property
    def distorted(self) -> bool:
        """Whether the lens moves some pixel.

        True for a model other than ``none`` with a non-zero coefficient, or one that is not a pinhole even
        with all-zero coefficients (Kannala-Brandt's equidistant projection, r = f θ).
        """
        return not self.lens.is_identity and (any(self.coeffs) or not self.lens.pinhole_at_zero)

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float: the camera matrix K."""
        return np.array([[self.fx, 0, self.ppx], [0, self.fy, self.ppy], [0, 0, 1]], dtype=float)

    @property
    def distortion(self) -> np.ndarray:
        """(5,) or (8,) float: the OpenCV pinhole distortion vector.

        Raises
        ------
        DepthfixError
            For a model OpenCV's pinhole functions do not implement
            (``inverse_brown_conrady``, ``kannala_brandt4``...): use
            :meth:`undistort` and an undistorted camera instead.
        """
        if self.lens.opencv_pinhole:
            return np.asarray(self.coeffs, dtype=float) if not self.lens.is_identity else np.zeros(5)
        raise DepthfixError(f"the {self.model} lens model has no OpenCV pinhole distortion vector",
                            hint="undistort the pixels with Intrinsics.undistort and use no distortion")

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Project camera-frame points to pixels, through the lens.

        Parameters
        ----------
        points_mm : (n, 3) float, mm
            Points in the camera frame, z > 0.

        Returns
        -------
        (n, 2) float, px
            NaN for points the lens model cannot map (past its fold).
        """
        p = _points(points_mm)
        with np.errstate(divide="ignore", invalid="ignore"):
            if not self.distorted:
                return np.column_stack((self.fx * p[:, 0] / p[:, 2] + self.ppx, self.fy * p[:, 1] / p[:, 2] + self.ppy))
            xd, yd = self.lens.distort(self.coeffs, p[:, 0] / p[:, 2], p[:, 1] / p[:, 2])
        return np.column_stack((self.fx * xd + self.ppx, self.fy * yd + self.ppy))

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """Observed pixels to where an undistorted camera with the same K sees them.

        Parameters
        ----------
        uv : (n, 2) float, px

        Returns
        -------
        (n, 2) float, px
            ``K @ rays(uv)``; NaN where the lens model has no inverse.
        """
        r = self.rays(uv)
        return np.column_stack((self.fx * r[:, 0] + self.ppx, self.fy * r[:, 1] + self.ppy))

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Camera-frame ray directions through pixels, distortion removed, scaled to z = 1.

        Parameters
        ----------
        uv : (n, 2) float, px
            Pixel positions (integers are pixel centres).

        Returns
        -------
        (n, 3) float
            ``(x, y, 1)`` with ``(x, y)`` the ideal normalised coordinates of
            the pixel (``((u - ppx) / fx, (v - ppy) / fy)`` without
            distortion); NaN rows where the lens model has no inverse.
        """
        uv = np.asarray(uv, dtype=float)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv must have shape (n, 2), got {uv.shape}")
        xd, yd = (uv[:, 0] - self.ppx) / self.fx, (uv[:, 1] - self.ppy) / self.fy
        x, y = self.lens.undistort(self.coeffs, xd, yd) if self.distorted else (xd, yd)
        return np.column_stack((x, y, np.where(np.isfinite(x), 1.0, np.nan)))

    def normalized(self, uv: np.ndarray) -> np.ndarray:
        """(n, 2) float: the ideal normalised coordinates ``(x/z, y/z)`` of pixels ``uv``, through the lens.

        The first two columns of :meth:`rays`.
        """
        return self.rays(uv)[:, :2]

    def project_normalized(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2) float, px: the pixels of ideal normalised coordinates ``(x/z, y/z)``, through the lens.

        :meth:`project` of the points ``(x, y, 1)``.
        """
        xy = np.asarray(xy, dtype=float)
        return self.project(np.column_stack((xy, np.ones(len(xy)))))

    def ray_map(self) -> np.ndarray:
        """(height, width, 3) float: :meth:`rays` of every pixel centre, computed once and cached (read-only)."""
        return _ray_map(self)

    def ray_window(self, rows: slice, cols: slice) -> np.ndarray:
        """(h, w, 3) float: :meth:`ray_map` over ``rows`` x ``cols`` (slices with steps of 1), the same numbers.

        A pinhole camera's rays are written for the window alone (a single
        frame that needs a pattern's window does not pay for the whole
        image's: 22 MB at 1280 x 720, mostly page faults); through a lens,
        the cached whole map is sliced (its inverse is computed once per
        intrinsics).

        >>> k = Intrinsics(width=8, height=6, fx=4.0, fy=4.0, ppx=3.5, ppy=2.5)
        >>> bool((k.ray_window(slice(1, 4), slice(2, 7)) == k.ray_map()[1:4, 2:7]).all())
        True
        """
        if self.distorted:
            return self.ray_map()[rows, cols]
        v0, v1, _ = rows.indices(self.height)
        u0, u1, _ = cols.indices(self.width)
        return _pinhole_rays(self, v0, v1, u0, u1)

    def deproject(self, depth_mm: np.ndarray) -> np.ndarray:
        """Deproject a whole depth image (paper Eq. 4), through the lens.

        Parameters
        ----------
        depth_mm : (height, width) float, mm
            z per pixel; 0 or NaN means no data.

        Returns
        -------
        (height, width, 3) float, mm
            Camera-frame points; NaN where there is no data (or the lens has
            no inverse).
        """
        d = np.asarray(depth_mm, dtype=float)
        if d.shape != (self.height, self.width):
            raise DepthfixError(f"depth image is {d.shape[1]}x{d.shape[0]} but the intrinsics say "
                                f"{self.width}x{self.height}", hint="use the intrinsics of the depth stream")
        d = np.where(d > 0, d, np.nan)
        if self.distorted:
            return d[:, :, None] * self.ray_map()
        u = (np.arange(self.width) - self.ppx) / self.fx
        v = (np.arange(self.height) - self.ppy) / self.fy
        return np.stack((d * u[None, :], d * v[:, None], d), axis=-1)

    def to_json(self) -> dict[str, Any]:
        """The ``intrinsics.json`` form (``baseline_mm`` and ``stereo_focal_px`` only when known)."""
        out: dict[str, Any] = {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                               "ppx": self.ppx, "ppy": self.ppy, "depth_scale": self.depth_scale, "model": self.model,
                               "coeffs": list(self.coeffs)}
        for name in ("baseline_mm", "stereo_focal_px"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out


@functools.lru_cache(maxsize=2)
def _ray_map(intr: Intrinsics) -> np.ndarray:
    """:meth:`Intrinsics.rays` of every pixel, written into one array (the same numbers, no (n, 2) pixel list)."""
    rays = _pinhole_rays(intr, 0, intr.height, 0, intr.width)  # through a lens: the distorted coordinates
    if intr.distorted:
        x, y = intr.lens.undistort(intr.coeffs, rays[..., 0].ravel(), rays[..., 1].ravel())
        rays[..., 0], rays[..., 1] = x.reshape(rays.shape[:2]), y.reshape(rays.shape[:2])
        rays[..., 2] = np.where(np.isfinite(rays[..., 0]), 1.0, np.nan)
    rays.setflags(write=False)
    return rays


def _pinhole_rays(intr: Intrinsics, v0: int, v1: int, u0: int, u1: int) -> np.ndarray:
    """(v1 - v0, u1 - u0, 3) float: ``((u - ppx) / fx, (v - ppy) / fy, 1)`` of the pixel centres of a window."""
    out = np.empty((max(v1 - v0, 0), max(u1 - u0, 0), 3))
    out[..., 0] = ((np.arange(u0, u1, dtype=float) - intr.ppx) / intr.fx)[None, :]
    out[..., 1] = ((np.arange(v0, v1, dtype=float) - intr.ppy) / intr.fy)[:, None]
    out[..., 2] = 1.0
    return out


def _points(points_mm: np.ndarray) -> np.ndarray:
    p = np.asarray(points_mm, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {p.shape}")
    return p


def load_intrinsics(path: str | Path, *, width: int | None = None, height: int | None = None,
                    depth_scale: float | None = None) -> Intrinsics:
    """Read ``intrinsics.json`` or the published ``camera_matrix.json``.

    Parameters
    ----------
    path : path
        The JSON file: ``fx, fy, ppx, ppy`` (px), ``width, height`` (px),
        ``depth_scale`` (m per unit), optionally ``model`` and ``coeffs``, and
        for stereo cameras ``baseline_mm`` (mm) and ``stereo_focal_px`` (px).
    width, height : int, optional
        Image size, for files that lack it (``camera_matrix.json``).
    depth_scale : float, optional
        Metres per depth unit; overrides the file's value.

    Raises
    ------
    DepthfixError
        An unreadable file, a missing field, or every invalid field (see
        :class:`Intrinsics`), naming the file.
    """
    path = Path(path)
    data = read_object(path, "intrinsics", required=_REQUIRED,
                       hint="it needs fx, fy, ppx, ppy (pixels), width, height and depth_scale")
    kwargs: dict[str, Any] = {k: data[k] for k in _FIELDS if k in data}
    kwargs.setdefault("width", width)
    kwargs.setdefault("height", height)
    if kwargs["width"] is None or kwargs["height"] is None:
        raise DepthfixError(f"intrinsics {path} lack width and height", hint="give the image size")
    if depth_scale is not None:
        kwargs["depth_scale"] = depth_scale
    if "coeffs" in kwargs and isinstance(kwargs["coeffs"], list):
        kwargs["coeffs"] = tuple(kwargs["coeffs"])
    try:
        return Intrinsics(**kwargs)
    except DepthfixError as exc:
        raise DepthfixError(f"intrinsics {path} are invalid", problems=exc.problems, hint=exc.hint) from None
