"""Per-feature fits and the figures VDI/VDE 2634 part 2 defines (PS, PF, SD, F).

For each sphere, cylinder and plate of the bundle, :func:`fit_features`
takes the registered points (fixture frame) whose closest reference face
belongs to the feature and that lie within ``tolerance_mm`` of it (plates:
within ``tolerance_mm`` of the nominal front plane and farther than
``Tolerances.fit_edge_margin_mm`` inside its edge, the front face being the
plate's faces whose normal is within ``fit_normal_tolerance_deg`` of the
plate's), fits it (:mod:`depthfix.evaluator.metrology.fits`) and compares it with the
feature's reference (:mod:`depthfix.evaluator.references.asbuilt`: nominal or as built).
Lengths in mm, angles in degrees:

sphere
    ``size_error_mm = 2 r - D_ref`` (PS); ``form_error_mm = max rho - min rho``
    (PF, radial residuals, the worst 0.3 % excluded and counted);
    ``center_error_mm = |c - c_ref|``.
cylinder
    ``size_error_mm = 2 r - D_ref``; ``form_error_mm`` as for spheres;
    ``axis_angle_error_deg`` the angle between the fitted and reference
    axes (0 to 90); ``center_error_mm`` the distance from the reference
    axis point to the fitted axis.
plate
    ``angle_error_deg = atan2(n_x, n_z) - angle_ref`` (the turn about +y,
    wrapped to +-180) when the reference has an angle, else the unsigned
    angle between the normals; ``flatness_mm`` (F) the range of the plane
    residuals (0.3 % excluded); ``plane_fit_rms_mm`` their RMS.
pairs of spheres
    ``error_mm = |c_a - c_b| - L_ref`` (SD), L_ref from the references'
    centres or an as-built distance.
resolved
    Per kind (sphere, cylinder): the smallest reference diameter whose fit
    is ``ok`` with ``|size_error_mm| <= Tolerances.resolved_size_error_fraction
    * D_ref``.

A fit that cannot be made says why in ``status`` and ``notes`` and reports
no figure: ``hidden`` (no pixel of the feature is expected from the pose, or
a plate's front face turns away from the camera),
``too_few_points``, ``ill_conditioned`` (a cap or arc under
``fit_min_arc_deg``), ``not_converged``, ``unsupported`` (no analytic fit
for the kind).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from depthfix.bundle import Bundle, FeatureSpec
from depthfix.evaluator.metrology.fits import (
    RadialFit,
    fit_cylinder,
    fit_plane,
    fit_sphere,
    form_range,
    orthonormal_basis,
)
from depthfix.evaluator.references.asbuilt import AsBuilt, FeatureReference, references
from depthfix.evaluator.references.distance import Distances
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["FITTED_KINDS", "FeatureFit", "FeatureFits", "Resolved", "Spacing", "fit_feature", "fit_features",
           "hull_lines", "select_points"]

FITTED_KINDS = ("sphere", "cylinder", "plate")


def _f(x: Any) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


@dataclass(frozen=True, eq=False)
class FeatureFit:
    """One feature's fit against its reference (see the module docstring).

    Attributes
    ----------
    label, kind, status : str
        ``status``: ``ok``, ``hidden``, ``too_few_points``, ``ill_conditioned``,
        ``not_converged`` or ``unsupported``.
    points : int
        Points fitted.
    excluded_points : int
        Left out of form and flatness (the worst 0.3 %).
    reference : FeatureReference or None
    measured : dict
        The fitted geometry (``diameter_mm``, ``center_mm``, ``axis``,
        ``normal``, ``angle_deg``, ``rms_mm``, ``arc_half_angle_deg``,
        ``radius_se_mm``, ``evaluations``), JSON-ready.
    size_error_mm, form_error_mm, center_error_mm, axis_angle_error_deg,
    angle_error_deg, flatness_mm, plane_fit_rms_mm : float or None
    notes : tuple of str
    """

    label: str
    kind: str
    status: str
    points: int = 0
    excluded_points: int = 0
    reference: FeatureReference | None = None
    measured: dict[str, Any] = field(default_factory=dict)
    size_error_mm: float | None = None
    form_error_mm: float | None = None
    center_error_mm: float | None = None
    axis_angle_error_deg: float | None = None
    angle_error_deg: float | None = None
    flatness_mm: float | None = None
    plane_fit_rms_mm: float | None = None
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """The fit converged and is well conditioned."""
        return self.status == "ok"

    def to_json(self) -> dict[str, Any]:
        """The ``metrics.features[i].fit`` object."""
        out: dict[str, Any] = {"status": self.status, "points": self.points, "excluded_points": self.excluded_points,
                               "measured": self.measured, "notes": list(self.notes),
                               "reference": None if self.reference is None else self.reference.to_json()}
        for name in ("size_error_mm", "form_error_mm", "center_error_mm", "axis_angle_error_deg",
                     "angle_error_deg", "flatness_mm", "plane_fit_rms_mm"):
            v = getattr(self, name)
            if v is not None or name in _FIGURES.get(self.kind, ()):
                out[name] = _f(v)
        return out


_FIGURES = {"sphere": ("size_error_mm", "form_error_mm", "center_error_mm"),
            "cylinder": ("size_error_mm", "form_error_mm", "center_error_mm", "axis_angle_error_deg"),
            "plate": ("angle_error_deg", "flatness_mm", "plane_fit_rms_mm")}


def _vec(v: np.ndarray) -> list[float]:
    return [float(x) for x in v]


def hull_lines(points: np.ndarray) -> np.ndarray | None:
    """The edges of the 2-D convex hull of ``points`` as lines ``a u + b v + c = 0``, outward unit normals.

    OpenCV's ``convexHull`` picks the hull's vertices; the lines are then computed in float64 from them,
    like Qhull's ``equations`` (``a u + b v + c <= 0`` inside, ``-(a u + b v + c)`` the distance inside).

    Parameters
    ----------
    points : (n, 2) float, mm

    Returns
    -------
    (k, 3) float or None
        ``[a, b, c]`` of each edge, counter-clockwise; ``None`` when the points span no area.
    """
    if len(points) < 3:
        return None
    idx = cv2.convexHull(np.asarray(points, dtype=np.float32), returnPoints=False).reshape(-1)
    p = np.asarray(points, dtype=np.float64)[idx]
    if len(p) < 3:
        return None
    q = np.roll(p, -1, axis=0)
    if float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1])) < 0:  # clockwise: turn it round
        p = p[::-1]
        q = np.roll(p, -1, axis=0)
    e = q - p
    length = np.hypot(e[:, 0], e[:, 1])
    if not np.all(length > 0):
        return None
    normal = np.column_stack((e[:, 1], -e[:, 0])) / length[:, None]
    return np.column_stack((normal, -np.einsum("ij,ij->i", normal, p)))


def _plate_frame(bundle: Bundle, feature: FeatureSpec,
                 tolerances: Tolerances) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """The plate's nominal normal, centre, its front face's 2D hull lines (from the nominal mesh) and basis."""
    mesh, labels = bundle.mesh, bundle.face_labels
    n = np.asarray(feature.params["normal"], dtype=float)
    n = n / np.linalg.norm(n)
    c = np.asarray(feature.params["center_mm"], dtype=float)
    e1, e2 = orthonormal_basis(n)
    basis = np.stack((e1, e2))
    cos = math.cos(math.radians(tolerances.fit_normal_tolerance_deg))
    sel = (labels == feature.face_label) & (np.asarray(mesh.face_normals) @ n > cos)
    v = np.asarray(mesh.vertices)[np.asarray(mesh.faces)[sel]].reshape(-1, 3)
    v = v[np.abs((v - c) @ n) < 0.05]
    return n, c, hull_lines((v - c) @ basis.T), basis


def select_points(points_mm: np.ndarray, distances: Distances, bundle: Bundle, feature: FeatureSpec, *,
                  tolerance_mm: float, tolerances: Tolerances = DEFAULT_TOLERANCES) -> np.ndarray:
    """Indices of the points a feature's fit uses (see the module docstring).

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        Registered points, fixture frame.
    distances : Distances
        Their distances to the reference mesh: the bundle's, or a registered
        scan's (:meth:`~depthfix.evaluator.references.scan.ScanReference.reference_mesh`,
        labelled with the bundle's face labels). Plate regions always come
        from the nominal mesh, so a scan's print error does not move them.
    bundle : Bundle
    feature : FeatureSpec
    tolerance_mm : float, mm
        Points farther from the reference are left out.
    tolerances : Tolerances

    Returns
    -------
    (k,) int
    """
    sel = distances.label == feature.face_label
    if feature.kind == "plate" and "normal" in feature.params:
        # by the nominal front plane, not by the closest face: near an edge a point below the
        # face is closer to the side, and choosing by closest face would trim one tail of the noise
        n, c, hull, basis = _plate_frame(bundle, feature, tolerances)
        idx = np.flatnonzero(sel & (np.abs((points_mm - c) @ n) < tolerance_mm))
        if hull is None or not len(idx):
            return idx[:0]
        uv = (np.take(points_mm, idx, axis=0) - c) @ basis.T
        depth = uv @ hull[:, :2].T + hull[:, 2]  # <= 0 inside, in mm (unit normals)
        return idx[np.all(depth <= -tolerances.fit_edge_margin_mm, axis=1)]
    return np.flatnonzero(sel & (np.abs(distances.signed_mm) < tolerance_mm))


def _unusable(fit: RadialFit, base: dict[str, Any], what: str, tol: Tolerances) -> FeatureFit | None:
    """The fit's status when it did not converge or is ill-conditioned, else ``None``."""
    if not fit.converged:
        return FeatureFit(**base, status="not_converged",
                          notes=(f"the {base['kind']} fit did not converge: {fit.message}",))
    if fit.arc_half_angle_deg < tol.fit_min_arc_deg:
        return FeatureFit(**base, status="ill_conditioned",
                          notes=(f"only {what} of half-angle {fit.arc_half_angle_deg:.1f} deg is seen (need "
                                 f"{tol.fit_min_arc_deg:g}): its radius cannot be told from its distance",))
    return None


def _sphere(p: np.ndarray, ref: FeatureReference, tol: Tolerances) -> FeatureFit:
    s = fit_sphere(p)
    keep, k = form_range(s.residuals_mm, tol.fit_form_exclusion_fraction)
    if k:
        s = fit_sphere(p[keep], start=(s.center_mm, s.radius_mm))
    measured = {"diameter_mm": 2 * s.radius_mm, "center_mm": _vec(s.center_mm), "rms_mm": s.rms_mm,
                "arc_half_angle_deg": s.arc_half_angle_deg, "radius_se_mm": _f(s.radius_se_mm),
                "evaluations": s.evaluations}
    base = {"label": ref.label, "kind": "sphere", "points": len(p), "excluded_points": k, "reference": ref,
            "measured": measured}
    bad = _unusable(s, base, "a cap", tol)
    if bad is not None:
        return bad
    return FeatureFit(**base, status="ok", size_error_mm=2 * s.radius_mm - ref.diameter_mm if ref.diameter_mm else None,
                      form_error_mm=float(np.ptp(s.residuals_mm)),
                      center_error_mm=None if ref.center_mm is None
                      else float(np.linalg.norm(s.center_mm - ref.center_mm)))


def _cylinder(p: np.ndarray, ref: FeatureReference, tol: Tolerances) -> FeatureFit:
    c = fit_cylinder(p)
    if not c.converged and ref.center_mm is not None and ref.axis is not None and ref.diameter_mm:
        c = fit_cylinder(p, start=(ref.center_mm, ref.axis, ref.diameter_mm / 2))
    keep, k = form_range(c.residuals_mm, tol.fit_form_exclusion_fraction)
    if k:
        c = fit_cylinder(p[keep], start=(c.point_mm, c.axis, c.radius_mm))
    measured = {"diameter_mm": 2 * c.radius_mm, "axis_point_mm": _vec(c.point_mm), "axis": _vec(c.axis),
                "rms_mm": c.rms_mm, "arc_half_angle_deg": c.arc_half_angle_deg,
                "radius_se_mm": _f(c.radius_se_mm), "evaluations": c.evaluations}
    base = {"label": ref.label, "kind": "cylinder", "points": len(p), "excluded_points": k, "reference": ref,
            "measured": measured}
    bad = _unusable(c, base, "an arc about the axis", tol)
    if bad is not None:
        return bad
    angle = offset = None
    if ref.axis is not None:
        a = ref.axis / np.linalg.norm(ref.axis)
        angle = math.degrees(math.acos(min(1.0, abs(float(c.axis @ a)))))
    if ref.center_mm is not None:
        d = ref.center_mm - c.point_mm
        offset = float(np.linalg.norm(d - (d @ c.axis) * c.axis))
    return FeatureFit(**base, status="ok", size_error_mm=2 * c.radius_mm - ref.diameter_mm if ref.diameter_mm else None,
                      form_error_mm=float(np.ptp(c.residuals_mm)), axis_angle_error_deg=angle, center_error_mm=offset)


def _plate(p: np.ndarray, ref: FeatureReference, tol: Tolerances) -> FeatureFit:
    n_ref = ref.normal if ref.normal is not None else np.array([0.0, 0.0, 1.0])
    try:
        f = fit_plane(p, toward=n_ref)
    except ValueError:
        return FeatureFit(ref.label, "plate", "ill_conditioned", len(p), reference=ref,
                          notes=("the plate's points are collinear: no plane",))
    keep, k = form_range(f.residuals_mm, tol.fit_form_exclusion_fraction)
    if k:
        f = fit_plane(p[keep], toward=n_ref)
    n = f.normal
    measured_angle = math.degrees(math.atan2(float(n[0]), float(n[2])))
    if ref.angle_deg is not None and abs(float(n_ref[1])) < 1e-9:
        err = (measured_angle - ref.angle_deg + 180.0) % 360.0 - 180.0
    else:
        err = math.degrees(math.acos(min(1.0, float(n @ n_ref))))
    measured = {"normal": _vec(n), "angle_deg": measured_angle, "tilt_deg": math.degrees(math.asin(float(n[1]))),
                "center_mm": _vec(f.point_mm), "rms_mm": f.rms_mm}
    return FeatureFit(ref.label, "plate", "ok", len(p), k, ref, measured, angle_error_deg=err,
                      flatness_mm=f.flatness_mm, plane_fit_rms_mm=f.rms_mm)


def fit_feature(points_mm: np.ndarray, reference: FeatureReference, *, expected_pixels: int | None = None,
                camera_mm: np.ndarray | None = None, tolerances: Tolerances = DEFAULT_TOLERANCES) -> FeatureFit:
    """Fit one feature's points and compare with its reference.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        The feature's points (:func:`select_points`), fixture frame.
    reference : FeatureReference
    expected_pixels : int, optional
        Pixels that should see the feature; 0 makes it ``hidden``.
    camera_mm : (3,) float, optional, mm
        The camera centre in the fixture frame; a plate whose front face
        turns away from it is ``hidden``.
    tolerances : Tolerances
        ``fit_min_points``, ``fit_form_exclusion_fraction``, ``fit_min_arc_deg``.

    Returns
    -------
    FeatureFit
    """
    p = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    kind = reference.kind
    if kind not in FITTED_KINDS:
        return FeatureFit(reference.label, kind, "unsupported", len(p),
                          notes=(f"no analytic fit for a {kind}",))
    if expected_pixels == 0:
        return FeatureFit(reference.label, kind, "hidden", len(p), reference=reference,
                          notes=("hidden from view: no pixel of the feature is expected from this pose",))
    if kind == "plate" and camera_mm is not None and reference.normal is not None and reference.center_mm is not None:
        sight = np.asarray(camera_mm, dtype=float) - reference.center_mm
        facing = math.degrees(math.acos(float(np.clip(reference.normal @ sight / np.linalg.norm(sight), -1, 1))))
        if facing >= 90.0 - tolerances.facing_margin_deg:
            return FeatureFit(reference.label, kind, "hidden", len(p), reference=reference,
                              notes=(f"hidden from view: the plate's front face turns {facing:.1f} deg from the "
                                     "camera (90 is edge-on)",))
    need = max(int(tolerances.fit_min_points), 5)
    if len(p) < need:
        return FeatureFit(reference.label, kind, "too_few_points", len(p), reference=reference,
                          notes=(f"too few points for a {kind} fit: {len(p)}, need {need}",))
    return {"sphere": _sphere, "cylinder": _cylinder, "plate": _plate}[kind](p, reference, tolerances)


@dataclass(frozen=True)
class Spacing:
    """The sphere-spacing error (SD) of one pair.

    Attributes
    ----------
    features : (str, str)
    nominal_mm, measured_mm, error_mm : float, mm
    reference : str
        ``nominal``, ``as-built`` (centres) or ``as-built distance``.
    """

    features: tuple[str, str]
    nominal_mm: float
    measured_mm: float
    error_mm: float
    reference: str

    def to_json(self) -> dict[str, Any]:
        """A ``metrics.spacing`` entry."""
        return {"features": list(self.features), "nominal_mm": self.nominal_mm, "measured_mm": self.measured_mm,
                "error_mm": self.error_mm, "reference": self.reference}


@dataclass(frozen=True)
class Resolved:
    """The smallest feature of a kind resolved (see the module docstring).

    Attributes
    ----------
    kind : str
    diameter_mm : float or None, mm
    feature : str or None
    bound_fraction : float
    resolved, unresolved : tuple of str
        Labels, smallest first.
    """

    kind: str
    diameter_mm: float | None
    feature: str | None
    bound_fraction: float
    resolved: tuple[str, ...]
    unresolved: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        """A ``metrics.resolved`` entry."""
        return {"diameter_mm": self.diameter_mm, "feature": self.feature,
                "bound": f"fit ok and |size_error_mm| <= {self.bound_fraction:g} x reference diameter",
                "resolved": list(self.resolved), "unresolved": list(self.unresolved)}


@dataclass(frozen=True, eq=False)
class FeatureFits:
    """Every feature's fit, the sphere spacings and the smallest features resolved."""

    fits: dict[str, FeatureFit]
    spacing: tuple[Spacing, ...]
    resolved: dict[str, Resolved]

    @property
    def spacing_max_abs_error_mm(self) -> float | None:
        """The largest |SD| over the pairs, mm."""
        return max((abs(s.error_mm) for s in self.spacing), default=None)

    def to_json(self) -> dict[str, Any]:
        """``fits`` (by label: each ``metrics.features[i].fit``), ``spacing``, its largest |SD| and ``resolved``."""
        return {"fits": {k: v.to_json() for k, v in self.fits.items()},
                "spacing": [s.to_json() for s in self.spacing],
                "spacing_max_abs_error_mm": self.spacing_max_abs_error_mm,
                "resolved": {k: v.to_json() for k, v in self.resolved.items()}}


def _spacings(fits: Mapping[str, FeatureFit], as_built: AsBuilt | None) -> tuple[Spacing, ...]:
    spheres = [f for f in fits.values() if f.kind == "sphere" and f.ok and f.reference is not None
               and f.reference.center_mm is not None]
    out = []
    for a, b in itertools.combinations(spheres, 2):
        key = tuple(sorted((a.label, b.label)))
        measured = float(np.linalg.norm(np.subtract(a.measured["center_mm"], b.measured["center_mm"])))
        if as_built is not None and key in as_built.spacing:
            nominal, source = float(as_built.spacing[key]), "as-built distance"
        else:
            nominal = float(np.linalg.norm(a.reference.center_mm - b.reference.center_mm))
            built = "as-built" in (a.reference.sources.get("center_mm"), b.reference.sources.get("center_mm"))
            source = "as-built" if built else "nominal"
        out.append(Spacing((a.label, b.label), nominal, measured, measured - nominal, source))
    return tuple(out)


def _resolved(fits: Mapping[str, FeatureFit], fraction: float) -> dict[str, Resolved]:
    out = {}
    for kind in ("sphere", "cylinder"):
        items = sorted((f for f in fits.values() if f.kind == kind and f.reference is not None
                        and f.reference.diameter_mm), key=lambda f: (f.reference.diameter_mm, f.label))
        if not items:
            continue
        good = [f for f in items if f.ok and f.size_error_mm is not None
                and abs(f.size_error_mm) <= fraction * f.reference.diameter_mm]
        out[kind] = Resolved(kind, good[0].reference.diameter_mm if good else None, good[0].label if good else None,
                             fraction, tuple(f.label for f in good),
                             tuple(f.label for f in items if f.label not in {g.label for g in good}))
    return out


def fit_features(points_mm: np.ndarray, distances: Distances, bundle: Bundle, *, tolerance_mm: float,
                 as_built: AsBuilt | None = None, expected_per_label: Mapping[int, int] | None = None,
                 camera_mm: np.ndarray | None = None,
                 tolerances: Tolerances = DEFAULT_TOLERANCES) -> FeatureFits:
    """Fit every sphere, cylinder and plate; then spacings and the smallest features resolved.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        Registered, cropped points, fixture frame.
    distances : Distances
        Their distances to the reference mesh (:func:`~depthfix.evaluator.references.distance.signed_distances`;
        see :func:`select_points`).
    bundle : Bundle
    tolerance_mm : float, mm
        Points farther than this from the reference are left out of the fits
        (the evaluation's inlier tolerance t).
    as_built : AsBuilt, optional
        Reference values measured on the print.
    expected_per_label : mapping, optional
        ``{face label: expected pixels}``; a feature with 0 is ``hidden``.
    camera_mm : (3,) float, optional, mm
        The camera centre in the fixture frame (``pose.camera_center_mm``);
        a plate facing away from it is ``hidden``.
    tolerances : Tolerances

    Returns
    -------
    FeatureFits
    """
    p = np.asarray(points_mm, dtype=float)
    refs = references(bundle, as_built)
    fits = {}
    for f in bundle.features:
        ref = refs.get(f.label, FeatureReference(f.label, f.kind))
        if f.kind not in FITTED_KINDS:
            fits[f.label] = fit_feature(np.zeros((0, 3)), ref, tolerances=tolerances)
            continue
        idx = select_points(p, distances, bundle, f, tolerance_mm=tolerance_mm, tolerances=tolerances)
        expected = None if expected_per_label is None else int(expected_per_label.get(f.face_label, 0))
        fits[f.label] = fit_feature(np.take(p, idx, axis=0), ref, expected_pixels=expected, camera_mm=camera_mm,
                                    tolerances=tolerances)
    return FeatureFits(fits=fits, spacing=_spacings(fits, as_built),
                       resolved=_resolved(fits, tolerances.resolved_size_error_fraction))
