"""``depthfix plan``: how a bundle will look to a camera, before anything is printed.

The numbers come from the simulator's own camera model and placement
(:func:`~depthfix.simulator.cameras.load_camera`,
:func:`~depthfix.simulator.pose.camera_pose`,
:func:`~depthfix.simulator.framing.check_view`) and from the ray caster it
renders with (:func:`depthfix.raycast.render_depth`, through the lens), so
they are what a noise-free simulated capture at that distance shows and what
the evaluator then measures:

- each marker's side in colour-image pixels (the mean of its four projected
  sides, as the detector's corners give it), with a warning below
  ``Tolerances.plan_min_marker_px``;
- per feature, the pixels whose ray first hits it and the pixel density on
  its camera-facing area (paper Eq. 2-3, the evaluator's rule for "facing");
- whether markers and pattern fit in the image and the pattern lies in the
  camera's depth range (the simulator's own check, as for ``--noise stereo``);
- a marker size that would reach the limit at this distance, and the range
  of distances at which both the limit and the field of view hold.

>>> p = plan_bundle(bundle_path, camera="D415", distance_mm=610.0)
>>> p.fits, [round(m.side_px) for m in p.markers]
(True, [30, 30, 30, 30])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bundle import Bundle, load_bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.pose import Pose
from depthfix.raycast import render_depth
from depthfix.simulator.cameras import CameraModel, load_camera
from depthfix.simulator.framing import check_view, depth_range_problem
from depthfix.simulator.pipeline import check_camera_size
from depthfix.simulator.pose import Placement, camera_pose
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["FeaturePlan", "MarkerPlan", "Plan", "StarPlan", "format_plan", "marker_sides_px", "plan_bundle",
           "star_plan"]

# Distances searched for the working range, mm, and the bisection's resolution, mm.
_SEARCH_MAX_MM = 20_000.0
_SEARCH_STEP_MM = 1.0
# The far end of the search, as a fraction of the camera's maximum depth (the pattern's
# depth must stay below it).
_FAR_FRACTION = 0.99


@dataclass(frozen=True)
class MarkerPlan:
    """One marker as the camera will see it.

    Attributes
    ----------
    id : int
    position : str
    size_mm : float
    side_px : float
        Mean of the four projected sides, px.
    min_side_px : float
        Shortest projected side, px.
    ok : bool
        ``min_side_px`` reaches the detection limit.
    """

    id: int
    position: str
    size_mm: float
    side_px: float
    min_side_px: float
    ok: bool


@dataclass(frozen=True)
class FeaturePlan:
    """One feature's expected sampling.

    Attributes
    ----------
    label : str
    pixels : int
        Pixels whose ray first hits the feature, count.
    facing_area_mm2 : float
        Its area facing the camera, mm².
    density_px_per_mm2 : float
        ``pixels / facing_area_mm2``, 1/mm² (0 with no facing area).
    spacing_mm : float
        Typical distance between neighbouring samples, ``1 / sqrt(density)``, mm.
    """

    label: str
    pixels: int
    facing_area_mm2: float
    density_px_per_mm2: float
    spacing_mm: float


@dataclass(frozen=True)
class StarPlan:
    """What the pixels can resolve of a Siemens star (a ``siemens-star`` feature).

    Along a circle of radius ``r`` the star's height has the period
    ``2 pi r / N``. A pixel spans ``z / f`` mm at the star's depth ``z``, so
    no period under the Nyquist period ``2 z / f`` can be seen at all: the
    star is useful from the radius of that period (or its central disc, if
    larger) out to its outer radius.

    Attributes
    ----------
    label : str
    sectors : int
    depth_mm : float, mm
        The camera to the star's mid-height, along the optical axis.
    pixel_mm : float, mm
        One pixel's footprint there, ``z / f``.
    nyquist_period_mm : float, mm
        ``2 z / f``.
    nyquist_radius_mm : float, mm
        The radius where the star's period is the Nyquist period.
    useful_radii_mm : (float, float) or None
        Radii whose period the pixels can resolve, on the sectors; None when
        none can (the whole star is under the Nyquist period).
    periods_mm : (float, float) or None
        The periods over those radii.
    """

    label: str
    sectors: int
    depth_mm: float
    pixel_mm: float
    nyquist_period_mm: float
    nyquist_radius_mm: float
    useful_radii_mm: tuple[float, float] | None
    periods_mm: tuple[float, float] | None


def star_plan(bundle: Bundle, intrinsics: Intrinsics, distance_mm: float) -> tuple[StarPlan, ...]:
    """The Nyquist limits of each Siemens star of a bundle seen frontally from ``distance_mm``.

    Parameters
    ----------
    bundle : Bundle
    intrinsics : Intrinsics
        ``fx``, ``fy`` give the focal length (their mean), px.
    distance_mm : float, mm
        Camera to the backplate's front face.

    Returns
    -------
    tuple of StarPlan
    """
    f_px = (intrinsics.fx + intrinsics.fy) / 2
    out = []
    for f in bundle.features:
        if f.kind != "siemens-star":
            continue
        p = f.params
        n, h = int(p["sectors"]), float(p["step_height_mm"])
        z = distance_mm - (float(p["center_mm"][2]) - bundle.front_z_mm) - h / 2
        nyq = 2 * z / f_px
        r_nyq = n * nyq / (2 * math.pi)
        lo, hi = max(r_nyq, float(p["inner_radius_mm"])), float(p["outer_radius_mm"])
        useful = (round(lo, 3), round(hi, 3)) if lo < hi else None
        periods = None if useful is None else (round(2 * math.pi * lo / n, 4), round(2 * math.pi * hi / n, 4))
        out.append(StarPlan(label=f.label, sectors=n, depth_mm=round(z, 3), pixel_mm=round(z / f_px, 5),
                            nyquist_period_mm=round(nyq, 5), nyquist_radius_mm=round(r_nyq, 4),
                            useful_radii_mm=useful, periods_mm=periods))
    return tuple(out)


@dataclass(frozen=True)
class Plan:
    """A bundle seen by a camera at a distance.

    Attributes
    ----------
    bundle, camera : str
        Names.
    distance_mm : float
        Camera to the backplate's front face, mm.
    min_marker_px : float
        The detection limit used, px.
    markers : tuple of MarkerPlan
    features : tuple of FeaturePlan
    fits : bool
        Markers and pattern are inside the image, and the pattern within the
        camera's stereo depth range.
    fit_problem : str or None
        Why not, as the simulator says it.
    suggested_marker_size_mm : float or None
        Marker size that reaches the limit at this distance (None if the markers are fine).
    working_range_mm : (float, float) or None
        Nearest and farthest distance at which everything fits and the markers reach the
        limit with their current size; None if no distance does.
    warnings : tuple of str
    stars : tuple of StarPlan
        Each Siemens star's Nyquist limits (:func:`star_plan`).
    """

    bundle: str
    camera: str
    distance_mm: float
    min_marker_px: float
    markers: tuple[MarkerPlan, ...]
    features: tuple[FeaturePlan, ...]
    fits: bool
    fit_problem: str | None
    suggested_marker_size_mm: float | None
    working_range_mm: tuple[float, float] | None
    warnings: tuple[str, ...] = field(default=())
    stars: tuple[StarPlan, ...] = field(default=())

    def to_json(self) -> dict[str, Any]:
        """The plan as plain JSON values."""
        return {"bundle": self.bundle, "camera": self.camera, "distance_mm": self.distance_mm,
                "min_marker_px": self.min_marker_px,
                "markers": [m.__dict__ for m in self.markers], "features": [f.__dict__ for f in self.features],
                "fits": self.fits, "fit_problem": self.fit_problem,
                "suggested_marker_size_mm": self.suggested_marker_size_mm,
                "working_range_mm": None if self.working_range_mm is None else list(self.working_range_mm),
                "warnings": list(self.warnings), "stars": [st.__dict__ for st in self.stars]}


def marker_sides_px(bundle: Bundle, intrinsics: Intrinsics, pose: Pose) -> np.ndarray:
    """(k, 4) float, px: each marker's projected side lengths (top, right, bottom, left), through the lens.

    Parameters
    ----------
    bundle : Bundle
    intrinsics : Intrinsics
    pose : Pose
    """
    out = []
    for m in bundle.markers:
        uv = intrinsics.project(pose.to_camera(m.corners_mm))
        out.append(np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1))
    return np.asarray(out)


def _pose(bundle: Bundle, distance_mm: float) -> Pose:
    return camera_pose(Placement(distance_mm=float(distance_mm)), bundle.front_z_mm)


def _fit_problem(bundle: Bundle, camera: CameraModel, distance_mm: float) -> str | None:
    """The simulator's objection to this placement (field of view, and the depth range), or None."""
    pose = _pose(bundle, distance_mm)
    try:
        check_view(bundle, camera, pose)
    except DepthfixError as exc:
        return exc.message
    return depth_range_problem(bundle, camera, pose)


def _smallest_px(bundle: Bundle, camera: CameraModel, distance_mm: float) -> float:
    sides = marker_sides_px(bundle, camera.intrinsics(), _pose(bundle, distance_mm))
    return float(np.nanmin(sides)) if np.isfinite(sides).any() else 0.0


def _bisect(ok: Any, good: float, bad: float) -> float:
    """The boundary between a distance where ``ok`` holds and one where it fails, to 1 mm."""
    while abs(bad - good) > _SEARCH_STEP_MM:
        mid = (good + bad) / 2
        good, bad = (mid, bad) if ok(mid) else (good, mid)
    return good


def _working_range(bundle: Bundle, camera: CameraModel, limit_px: float) -> tuple[float, float] | None:
    """Nearest distance that fits and farthest at which the markers reach the limit, mm.

    Up to the camera's maximum depth, fitting only gets easier with distance
    and marker pixels only fewer, so each boundary is found by bisection.
    """
    def fits(d: float) -> bool:
        return _fit_problem(bundle, camera, d) is None

    def big(d: float) -> bool:
        return _smallest_px(bundle, camera, d) >= limit_px

    lo = float(bundle.reference.bounds[1, 2] - bundle.front_z_mm) + 1.0
    hi = min(_SEARCH_MAX_MM, _FAR_FRACTION * camera.max_depth_mm)
    if lo >= hi:
        return None  # fitting fails again past the depth range
    if not fits(hi) or not big(lo):
        return None
    near = lo if fits(lo) else _bisect(fits, hi, lo)
    far = hi if big(hi) else _bisect(big, lo, hi)
    return (float(round(near)), float(round(far))) if near <= far else None


def plan_bundle(bundle: str | Path | Bundle, *, camera: str | Path | CameraModel = "D415",
                distance_mm: float = 610.0, tol: Tolerances = DEFAULT_TOLERANCES,
                limits: Limits = DEFAULT_LIMITS) -> Plan:
    """Predict what a camera at ``distance_mm`` sees of a bundle.

    Parameters
    ----------
    bundle : path or Bundle
    camera : str, path or CameraModel
        A simulator preset or camera JSON.
    distance_mm : float
        Camera centre to the backplate's front face along the optical axis, mm (frontal, no tilt).
    tol : Tolerances
        ``plan_min_marker_px`` and ``facing_margin_deg``.
    limits : Limits
        ``max_camera_pixels``.

    Raises
    ------
    DepthfixError
        For an unreadable bundle, an unknown or oversized camera or a bad distance.
    """
    b = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
    cam = load_camera(camera)
    check_camera_size(cam, limits)
    pose = _pose(b, distance_mm)  # validates distance_mm (Placement)
    intr = cam.intrinsics()
    limit = tol.plan_min_marker_px
    sides = marker_sides_px(b, intr, pose)
    markers = tuple(MarkerPlan(id=m.id, position=m.position, size_mm=m.size_mm, side_px=round(float(s.mean()), 3),
                               min_side_px=round(float(s.min()), 3), ok=bool(s.min() >= limit))
                    for m, s in zip(b.markers, sides, strict=True))
    problem = _fit_problem(b, cam, distance_mm)
    _, faces = render_depth(b.reference, intr, pose)
    hit = faces[faces >= 0]
    counts = np.bincount(b.face_labels[hit], minlength=int(b.face_labels.max()) + 1)
    view = pose.view_direction
    mesh = b.reference
    facing = (np.asarray(mesh.face_normals) @ view) < -math.sin(math.radians(tol.facing_margin_deg))
    area = np.bincount(b.face_labels, weights=np.asarray(mesh.area_faces) * facing,
                       minlength=int(b.face_labels.max()) + 1)
    features = []
    for f in b.features:
        px, a = int(counts[f.face_label]), float(area[f.face_label])
        density = px / a if a > 0 else 0.0
        features.append(FeaturePlan(label=f.label, pixels=px, facing_area_mm2=round(a, 3),
                                    density_px_per_mm2=round(density, 4),
                                    spacing_mm=round(1 / math.sqrt(density), 4) if density > 0 else math.inf))
    smallest = float(np.nanmin(sides)) if np.isfinite(sides).any() else 0.0
    suggestion = None
    warnings = []
    if smallest <= 0:
        warnings.append(f"the markers do not reach the {cam.name}'s image at {distance_mm:g} mm")
    elif smallest < limit:
        size = max(m.size_mm for m in b.markers)
        suggestion = math.ceil(size * limit / smallest * 2) / 2
        warnings.append(f"markers are {smallest:.1f} px across at {distance_mm:g} mm, below the {limit:g} px "
                        f"that reliable subpixel corners need; use --set marker_size_mm={suggestion:g} "
                        f"(check that it still fits the backplate) or come closer")
    for f in features:
        if f.pixels == 0:
            warnings.append(f"feature {f.label} receives no pixels from {cam.name} at {distance_mm:g} mm")
    if problem:
        warnings.append(problem)
    stars = star_plan(b, intr, float(distance_mm))
    warnings += [f"{st.label}: every period of the star is under the {cam.name}'s Nyquist period "
                 f"{st.nyquist_period_mm:.2f} mm at {distance_mm:g} mm; come closer" for st in stars
                 if st.useful_radii_mm is None]
    return Plan(bundle=b.name, camera=cam.name, distance_mm=float(distance_mm), min_marker_px=limit,
                markers=markers, features=tuple(features), fits=problem is None, fit_problem=problem,
                suggested_marker_size_mm=suggestion,
                working_range_mm=_working_range(b, cam, limit), warnings=tuple(warnings), stars=stars)


def format_plan(p: Plan) -> str:
    """The plan as the text ``depthfix plan`` prints (the density in 1/mm², the metric registry's unit)."""
    unit = "1/mm²"  # the simulator sits below the evaluator's registry; tests/test_units.py holds them alike
    lines = [f"{p.bundle} seen by {p.camera} at {p.distance_mm:g} mm (frontal)",
             f"fits the field of view: {'yes' if p.fits else 'no: ' + str(p.fit_problem)}",
             "", "marker  position      size mm  side px  min px", *(
                 f"{m.id:<7} {m.position:<13} {m.size_mm:>7g}  {m.side_px:>7.1f}  {m.min_side_px:>6.1f}"
                 + ("" if m.ok else f"  < {p.min_marker_px:g} px") for m in p.markers),
             "", f"feature               pixels   facing mm²   {unit:>6}   spacing mm", *(
                 f"{f.label:<20} {f.pixels:>7}   {f.facing_area_mm2:>10.1f}   {f.density_px_per_mm2:>6.3f}   "
                 f"{f.spacing_mm:>10.3f}" for f in p.features), ""]
    if p.working_range_mm:
        near, far = p.working_range_mm
        lines.append(f"works (fits, in depth range, markers >= {p.min_marker_px:g} px) from {near:g} to {far:g} mm "
                     f"with these markers")
    else:
        lines.append(f"no distance both fits and keeps these markers >= {p.min_marker_px:g} px")
    for st in p.stars:
        lines.append(f"{st.label}: a pixel spans {st.pixel_mm:.3f} mm at {st.depth_mm:g} mm, so no period under "
                     f"{st.nyquist_period_mm:.3f} mm (Nyquist, 2 z / f) is resolved: the {st.sectors} sectors' "
                     f"period reaches it at r = {st.nyquist_radius_mm:.1f} mm")
        if st.useful_radii_mm and st.periods_mm:
            lines.append(f"{st.label}: useful from r = {st.useful_radii_mm[0]:g} to {st.useful_radii_mm[1]:g} mm "
                         f"(periods {st.periods_mm[0]:g} to {st.periods_mm[1]:g} mm)")
    if p.suggested_marker_size_mm:
        lines.append(f"suggested marker size at {p.distance_mm:g} mm: {p.suggested_marker_size_mm:g} mm")
    lines += [f"warning: {w}" for w in p.warnings]
    return "\n".join(lines)
