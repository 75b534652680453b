"""Depth-quality metrics of a registered, cropped cloud: in total and per feature.

The paper's two metrics:

``rmse_mm``
    Eq. 1, over every cropped point.
``density_px_per_mm2``
    Eq. 2 and 3: points within the tolerance t per mm² of pattern area that
    faces the camera. The viewing direction comes from the registration; a
    face counts when its normal points against it by more than
    ``Tolerances.facing_margin_deg`` beyond edge-on.

And beyond the paper: ``bias_mm`` (mean signed distance), ``std_mm``,
``p50_abs_mm``, ``p95_abs_mm``, ``max_abs_mm``, ``inlier_fraction`` (share
within t), ``points_in_roi`` and ``completeness``: points within t divided by
the pixels that should see the pattern, found by ray-casting the reference
mesh from the registered camera (so occluded parts are not expected). Only
points and pixels of the pattern's features enter it.

Per feature, a point belongs to the feature of its closest face and an expected
pixel to the feature its ray hits; points and pixels of non-feature faces (the
window's walls) form the ``other`` group, so counts sum to the totals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.evaluator.cloud import Rect
from depthfix.evaluator.cropping import CropBox, projected_rect
from depthfix.evaluator.quantiles import percentiles
from depthfix.evaluator.references.distance import Distances
from depthfix.pose import Pose
from depthfix.raycast import cast_rays, pixel_rays
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["OTHER_LABEL", "ErrorStats", "FeatureMetrics", "Metrics", "OtherMetrics", "PatternMetrics", "error_stats",
           "expected_pixels", "facing_area_mm2", "measure"]

OTHER_LABEL = "other"
"""Group of points whose closest face belongs to no feature."""

_JSON_DIGITS = 9


def _json(x: Any) -> Any:
    """A metric value for ``result.json``: floats rounded (None when not finite), the rest plain."""
    if isinstance(x, bool) or x is None:
        return x
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return round(float(x), _JSON_DIGITS) if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _json(v) for k, v in x.items()}
    if isinstance(x, list | tuple | np.ndarray):
        return [_json(v) for v in (x.tolist() if isinstance(x, np.ndarray) else x)]
    return x


def _ratio(num: float, den: float) -> float:
    return num / den if den > 0 else float("nan")


@dataclass(frozen=True)
class ErrorStats:
    """Summary statistics of a group's signed errors.

    Statistics are NaN for a group without points (``None`` in JSON).

    Attributes
    ----------
    points : int
    within_tolerance : int
        Points with ``|error| < t``.
    rmse_mm, bias_mm, std_mm : float, mm
        Root mean square, mean and standard deviation of the signed errors.
    p50_abs_mm, p95_abs_mm, max_abs_mm : float, mm
        Median, 95th percentile and largest ``|error|``.
    """

    points: int
    within_tolerance: int
    rmse_mm: float
    bias_mm: float
    std_mm: float
    p50_abs_mm: float
    p95_abs_mm: float
    max_abs_mm: float

    @property
    def inlier_fraction(self) -> float:
        """Share of the points within the tolerance (NaN without points)."""
        return _ratio(self.within_tolerance, self.points)

    def to_json(self) -> dict[str, Any]:
        """The statistics with ``result.json``'s key names."""
        return _json({**{f.name: getattr(self, f.name) for f in fields(self)},
                      "inlier_fraction": self.inlier_fraction})


def error_stats(signed_mm: np.ndarray, tolerance_mm: float) -> ErrorStats:
    """Summary statistics of signed errors.

    Parameters
    ----------
    signed_mm : (n,) float, mm
    tolerance_mm : float, mm
        The inlier tolerance t.

    Returns
    -------
    ErrorStats

    Examples
    --------
    >>> s = error_stats(np.array([-1.0, 0.5, 2.5, -3.0]), tolerance_mm=2.0)
    >>> s.points, s.within_tolerance, s.inlier_fraction, s.bias_mm, s.max_abs_mm
    (4, 2, 0.5, -0.25, 3.0)
    >>> error_stats(np.zeros(0), 2.0).to_json()["rmse_mm"] is None
    True
    """
    e = np.asarray(signed_mm, dtype=float)
    a = np.abs(e)
    n = len(e)
    if n == 0:
        nan = float("nan")
        return ErrorStats(0, 0, nan, nan, nan, nan, nan, nan)
    p50, p95 = percentiles(a, (50, 95))  # np.percentile's bits
    return ErrorStats(points=n, within_tolerance=int(np.count_nonzero(a < tolerance_mm)),
                      rmse_mm=float(np.sqrt(np.mean(e**2))), bias_mm=float(e.mean()), std_mm=float(e.std()),
                      p50_abs_mm=float(p50), p95_abs_mm=float(p95), max_abs_mm=float(a.max()))


@dataclass(frozen=True)
class FeatureMetrics:
    """The metrics of one feature of the pattern.

    Attributes
    ----------
    label, kind : str
        As in ``fixture.json``.
    params : dict
        The feature's parameters (``radius_mm``...), as in ``fixture.json``.
    face_label : int
    errors : ErrorStats
        Of the points whose closest face is the feature's.
    facing_area_mm2 : float, mm²
        The feature's camera-facing area (paper Eq. 3).
    expected_pixels : int
        Pixels whose ray from the registered camera first hits the feature.
    """

    label: str
    kind: str
    params: dict[str, Any]
    face_label: int
    errors: ErrorStats
    facing_area_mm2: float
    expected_pixels: int

    @property
    def density_px_per_mm2(self) -> float:
        """Points within t per mm² of facing area (paper Eq. 2), NaN without area."""
        return _ratio(self.errors.within_tolerance, self.facing_area_mm2)

    @property
    def completeness(self) -> float:
        """Points within t over the pixels expected on the feature, NaN when none are expected."""
        return _ratio(self.errors.within_tolerance, self.expected_pixels)

    def to_json(self) -> dict[str, Any]:
        """One entry of ``metrics.features`` in ``result.json``."""
        return _json({"label": self.label, "kind": self.kind, "params": self.params, "face_label": self.face_label,
                      **self.errors.to_json(), "facing_area_mm2": self.facing_area_mm2,
                      "density_px_per_mm2": self.density_px_per_mm2, "expected_pixels": self.expected_pixels,
                      "completeness": self.completeness})


@dataclass(frozen=True)
class PatternMetrics:
    """The metrics over every cropped point (``metrics.totals``).

    Attributes
    ----------
    errors : ErrorStats
        Of every cropped point (features and other faces).
    facing_area_mm2 : float, mm²
        Camera-facing area of the pattern's features.
    expected_pixels : int
        Pixels expected on the pattern's features.
    pattern_within_tolerance : int
        Points within t whose closest face is a feature's (completeness
        counts only these).
    """

    errors: ErrorStats
    facing_area_mm2: float
    expected_pixels: int
    pattern_within_tolerance: int

    @property
    def density_px_per_mm2(self) -> float:
        """Points within t per mm² of the pattern's facing area (paper Eq. 2)."""
        return _ratio(self.errors.within_tolerance, self.facing_area_mm2)

    @property
    def completeness(self) -> float:
        """Feature points within t over the pixels expected on features."""
        return _ratio(self.pattern_within_tolerance, self.expected_pixels)

    def to_json(self) -> dict[str, Any]:
        """``metrics.totals`` in ``result.json``."""
        return _json({**self.errors.to_json(), "facing_area_mm2": self.facing_area_mm2,
                      "density_px_per_mm2": self.density_px_per_mm2, "expected_pixels": self.expected_pixels,
                      "completeness": self.completeness, "points_in_roi": self.errors.points})


@dataclass(frozen=True)
class OtherMetrics:
    """Points and pixels of faces that belong to no feature (``metrics.other``).

    Attributes
    ----------
    errors : ErrorStats
    expected_pixels : int
    face_labels : tuple of int
        The faces these points are closest to (the window's walls, the plate...).
    """

    errors: ErrorStats
    expected_pixels: int
    face_labels: tuple[int, ...]

    def to_json(self) -> dict[str, Any]:
        """``metrics.other`` in ``result.json``."""
        return _json({**self.errors.to_json(), "expected_pixels": self.expected_pixels,
                      "face_labels": list(self.face_labels)})


@dataclass(frozen=True)
class Metrics:
    """All metrics of an evaluation, in total and per feature.

    Attributes
    ----------
    totals : PatternMetrics
    features : tuple of FeatureMetrics
        In ``fixture.json`` order.
    other : OtherMetrics
    tolerance_mm : float, mm
        The inlier tolerance t they were computed with.
    """

    totals: PatternMetrics
    features: tuple[FeatureMetrics, ...]
    other: OtherMetrics
    tolerance_mm: float

    def feature(self, label: str) -> FeatureMetrics:
        """The metrics of the feature ``label``."""
        for f in self.features:
            if f.label == label:
                return f
        raise KeyError(label)

    def to_json(self) -> dict[str, Any]:
        """The ``metrics`` entry of ``result.json``."""
        return {"totals": self.totals.to_json(), "features": [f.to_json() for f in self.features],
                OTHER_LABEL: self.other.to_json()}


def facing_area_mm2(bundle: Bundle, pose: Pose, tolerances: Tolerances = DEFAULT_TOLERANCES) -> dict[int, float]:
    """Camera-facing area of each face label (paper Eq. 3).

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
        Gives the viewing direction in the fixture frame.
    tolerances : Tolerances
        ``facing_margin_deg``.

    Returns
    -------
    dict
        ``{face label: area mm²}`` for every label of the reference mesh.
    """
    mesh = bundle.mesh
    labels = bundle.face_labels
    c = pose.view_direction
    cos_limit = math.sin(math.radians(tolerances.facing_margin_deg))
    facing = (np.asarray(mesh.face_normals) @ c) < -cos_limit
    area = np.asarray(mesh.area_faces)
    uniq = np.unique(labels)
    sums = np.bincount(np.searchsorted(uniq, labels), weights=area * facing, minlength=len(uniq))
    return {int(k): float(v) for k, v in zip(uniq, sums, strict=True)}


def expected_pixels(bundle: Bundle, pose: Pose, intrinsics: Intrinsics, box: CropBox,
                    rect: Rect | None = None) -> tuple[int, dict[int, int], np.ndarray]:
    """Pixels whose ray from the registered camera first hits the reference mesh inside the box.

    Parameters
    ----------
    bundle : Bundle
    pose : Pose
    intrinsics : Intrinsics
    box : CropBox
    rect : (u0, v0, u1, v1), optional
        Pixel rectangle to cast (default: the box's projection).

    Returns
    -------
    total : int
    per_label : dict
        ``{face label: pixels}``.
    pixels : (k, 2) int
        The expected pixels.

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> from depthfix.evaluator.cropping import crop_box
    >>> bundle, capture = load_bundle(bundle_path), read_capture(capture_path)
    >>> total, per_label, pixels = expected_pixels(bundle, capture.truth.pose, capture.intrinsics,
    ...                                            crop_box(bundle, 3.0))
    >>> total == len(pixels) == sum(per_label.values())
    True
    >>> sorted(per_label) == sorted(f.face_label for f in bundle.features)  # the six cylinders
    True
    """
    w, h = intrinsics.width, intrinsics.height
    if rect is None:
        rect = projected_rect(box, pose, intrinsics)
    u0, v0, u1, v1 = (0, 0, w, h) if rect is None else rect
    u0, v0, u1, v1 = max(0, u0), max(0, v0), min(w, u1), min(h, v1)
    if u1 <= u0 or v1 <= v0:
        return 0, {}, np.zeros((0, 2), dtype=np.int64)
    vv, uu = np.mgrid[v0:v1, u0:u1]
    uv = np.column_stack((uu.ravel(), vv.ravel()))
    d = pixel_rays(intrinsics, uv.astype(float)) @ pose.R_camera_from_fixture
    origin = pose.camera_center_mm  # one origin for every ray: cast_rays's camera path
    hits = cast_rays(bundle.mesh, origin, d)
    rays = np.flatnonzero(hits.hit)  # hit points and the box test only where a ray hits
    ok = np.zeros(len(uv), dtype=bool)
    ok[rays[box.contains(origin + hits.t[rays, None] * np.take(d, rays, axis=0))]] = True  # take: rows, fast
    labels = bundle.face_labels[hits.face[ok]]
    uniq, counts = np.unique(labels, return_counts=True)
    return int(ok.sum()), {int(k): int(v) for k, v in zip(uniq, counts, strict=True)}, np.compress(ok, uv, axis=0)


def measure(distances: Distances, bundle: Bundle, pose: Pose, expected_per_label: dict[int, int],
            tolerance_mm: float,
            tolerances: Tolerances = DEFAULT_TOLERANCES) -> Metrics:
    """All metrics, in total and per feature.

    Parameters
    ----------
    distances : Distances
        Of the cropped points.
    bundle : Bundle
    pose : Pose
        The registration (viewing direction for the facing area).
    expected_per_label : dict
        ``{face label: pixels}`` that should see the pattern (see
        :func:`expected_pixels`).
    tolerance_mm : float, mm
        The inlier tolerance t.
    tolerances : Tolerances

    Returns
    -------
    Metrics

    Examples
    --------
    Three points planted on the r = 1 mm cylinder, two 0.5 mm in front of it
    and one 3 mm behind, where four pixels should see it:

    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.evaluator.references.distance import Distances
    >>> bundle = load_bundle(bundle_path)
    >>> cyl = bundle.features[0].face_label
    >>> d = Distances(np.array([0.5, 0.5, -3.0]), np.zeros((3, 3)), np.zeros(3, int), np.full(3, cyl))
    >>> frontal = Pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 616.35]))
    >>> m = measure(d, bundle, frontal, {cyl: 4}, tolerance_mm=2.0)
    >>> m.totals.errors.within_tolerance, m.totals.completeness, m.features[0].completeness
    (2, 0.5, 0.5)
    """
    areas = facing_area_mm2(bundle, pose, tolerances)
    feature_labels = [f.face_label for f in bundle.features]
    is_feature = np.isin(distances.label, feature_labels)
    pattern_within = int(np.count_nonzero(is_feature & (distances.abs_mm < tolerance_mm)))
    totals = PatternMetrics(errors=error_stats(distances.signed_mm, tolerance_mm),
                            facing_area_mm2=float(sum(areas.get(k, 0.0) for k in feature_labels)),
                            expected_pixels=int(sum(v for k, v in expected_per_label.items() if k in feature_labels)),
                            pattern_within_tolerance=pattern_within)
    features = tuple(
        FeatureMetrics(label=f.label, kind=f.kind, params=f.params, face_label=f.face_label,
                       errors=error_stats(distances.signed_mm[distances.label == f.face_label], tolerance_mm),
                       facing_area_mm2=areas.get(f.face_label, 0.0),
                       expected_pixels=int(expected_per_label.get(f.face_label, 0)))
        for f in bundle.features)
    other = OtherMetrics(errors=error_stats(distances.signed_mm[~is_feature], tolerance_mm),
                         expected_pixels=int(sum(v for k, v in expected_per_label.items() if k not in feature_labels)),
                         face_labels=tuple(sorted(int(k) for k in np.unique(distances.label[~is_feature]))))
    return Metrics(totals=totals, features=features, other=other, tolerance_mm=float(tolerance_mm))
