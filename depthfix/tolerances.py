"""The one documented tolerance object: thresholds and evaluation defaults.

Every numeric threshold that decides pass, fail or refuse lives here, with its
unit and its reason, and so do the evaluation's published defaults (the crop
and inlier tolerances). Code takes a :class:`Tolerances` (default
:data:`DEFAULT_TOLERANCES`) instead of hard-coding a number, and uses the one
it is given. Resource limits (how large an input may be) are not tolerances:
they live in :mod:`depthfix.limits`. Thresholds that only tests use live in
the tests.

>>> DEFAULT_TOLERANCES.registration_max_rms_mm
2.0
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT_TOLERANCES", "Tolerances"]


@dataclass(frozen=True)
class Tolerances:
    """Thresholds used across generation, simulation and evaluation.

    Attributes
    ----------
    chordal_deviation_mm : float
        Largest allowed gap between the analytic surface and the reference
        mesh (measured at edge midpoints and triangle centroids), mm. 0.01 mm
        is 1 % of a good camera's error at 610 mm.
    mesher_deflection_mm : float
        Linear deflection handed to OCP's ``BRepMesh_IncrementalMesh`` in
        absolute mode, mm. The real sag is about twice this, so it is set to
        well under half of ``chordal_deviation_mm``; the generator measures the
        real sag and refuses a mesh that exceeds ``chordal_deviation_mm``.
    mesher_angular_deflection_rad : float
        Angular deflection for the mesher, radians.
    geometry_agreement_mm : float
        Agreement required between two renderings of the same geometric fact
        (fixture.json corners versus DXF, SVG, sticker sheet), mm.
    min_feature_thickness_mm : float
        Thinnest printable wall or feature (about two nozzle widths), mm.
    min_marker_clearance_mm : float
        Smallest gap between a marker's black square and the window, a screw
        hole or the plate edge, mm.
    registration_max_rms_mm : float
        The evaluator refuses a registration whose corner RMS exceeds this, mm.
    crop_tolerance_mm : float
        Growth of the pattern's box before cropping, mm (published: 3 mm).
    density_tolerance_mm : float
        A point within this distance of the mesh counts toward density, mm
        (published: 2 mm).
    min_markers : int
        The evaluator needs at least this many usable markers (three give a
        rigid pose from non-collinear corners with redundancy), count.
    corner_plane_min_samples : int
        A marker is usable for the depth-plane corner method only with at
        least this many valid depth pixels inside its quadrilateral, count.
    corner_plane_inlier_mm : float
        Floor of the RANSAC inlier threshold of the per-marker plane fit, mm;
        the threshold used is the larger of this and 3 robust sigmas of the
        residuals, so it follows the camera's noise.
    registration_outlier_mm : float
        Floor of the corner outlier threshold in registration, mm; a corner is
        rejected when its residual exceeds the larger of this and 3 times the
        median corner residual.
    pnp_max_reprojection_px : float
        The evaluator refuses a colour-only (PnP) pose whose corner
        reprojection RMS exceeds this, px.
    facing_margin_deg : float
        In the density's pattern area (paper Eq. 3) a face counts as facing
        the camera when its normal is more than 90 deg plus this margin from
        the viewing direction, degrees. The margin keeps faces that are exactly
        edge-on to a fronto-parallel camera (plate sides, cylinder ends) from
        flipping in and out of the area with the registration's last 0.01 deg;
        such faces receive no pixels.
    max_unsupported_overhang_mm2 : float
        With ``supports=false``, a feature whose faces steeper than
        ``max_overhang_deg`` (and not on the bed) add up to more than this
        area is refused, mm². One square millimetre ignores the odd facet of
        a tessellated curve that lands just past the angle.
    visibility_ray_pitch_mm : float
        Spacing of the orthographic rays cast from +z over the window to find
        features hidden from a frontal camera, mm. It is well under the
        printable minimum, so every printable feature that shows at all is
        hit by several rays.
    plan_min_marker_px : float
        Marker side in the colour image below which ``depthfix plan`` warns
        that detection and subpixel corners become unreliable, px.
    temporal_min_valid_frames : int
        A pixel's temporal standard deviation counts toward a sequence's noise
        only with depth in at least this many frames (and
        ``temporal_min_valid_fraction`` of them), count. Two samples give a
        standard deviation with one degree of freedom, too noisy to summarise.
    temporal_min_valid_fraction : float
        The share of a sequence's frames a pixel needs depth in for its
        temporal standard deviation to count, fraction.
    fit_min_points : int
        A feature fit (sphere, cylinder, plane) or a DQT plane region with
        fewer points is not made and says so, count.
    fit_form_exclusion_fraction : float
        Share of the worst points (largest absolute residual) a form or
        flatness figure may leave out; VDI/VDE 2634-2 allows up to 0.3 %,
        fraction. The count left out is reported.
    fit_min_arc_deg : float
        A sphere fit whose points span a cap of half-angle below this (a
        cylinder fit, an arc of half-angle below this about its axis) cannot
        separate the radius from the centre's distance, and its size is not
        reported, degrees.
    fit_normal_tolerance_deg : float
        A plate's point is on its front face when the closest reference
        face's normal is within this of the plate's nominal normal, degrees.
    fit_edge_margin_mm : float
        Points closer than this to the edge of a plate's front face are left
        out of its plane fit (mixed pixels at the rim), mm.
    resolved_size_error_fraction : float
        A sphere or cylinder counts as resolved when its fit converged and its
        size error is at most this fraction of its reference diameter
        (``metrics.resolved``), fraction.
    absolute_outlier_mads : float
        Points whose range error lies more than this many scaled median
        absolute deviations (1.4826 MAD) from the median are left out of the
        absolute range fit (edges, mixed pixels), count of MADs.
    absolute_outlier_floor_mm : float
        Floor of that outlier gate, so noise-free captures keep their points, mm.
    pnp_corner_floor_px : float
        Floor on the corner error per image coordinate that the colour-only
        pose's covariance is computed with, px: the residuals cannot see a
        corner error that looks like a pose, and corner detection on real
        images is not better than this (:mod:`depthfix.evaluator.metrology.poseuncertainty`).
    absolute_max_se_pct : float
        ``depth_scale_error_pct``, ``z_accuracy_pct`` and ``bias_mm`` are
        withheld (null, with a note) when their standard error, the colour
        pose's included, exceeds this, % (of the range for ``bias_mm``): a
        quarter of the 1 % errors these figures are read for.
    dqt_edge_margin_mm : float
        A DQT plane region is eroded by this much at every edge (window,
        plate rims, pattern plate), so mixed pixels stay out, mm.
    dqt_sticker_margin_mm : float
        The backplate region leaves out each marker's black square grown by
        this on every side (the sticker's white quiet zone, 1/6 of a 20 mm
        4x4 marker, and its cut edge), mm.
    scan_max_residual_mm : float
        A reference scan whose RMS distance to the nominal mesh after ICP
        exceeds this does not register and is refused, mm. The nominal
        pattern's camera-facing surface must lie within this RMS of the scan
        too (the other way round), mm.
    scan_min_coverage : float
        Least fraction of the nominal pattern's camera-facing surface (samples
        facing +z) a reference scan must come within ``scan_max_residual_mm``
        of: one triangle or half a scan lies on the nominal, but does not
        cover it, fraction.
    scan_size_tolerance_pct : float
        A reference scan's extent (its oriented bounding box's two largest
        sides) must agree with the nominal part's within this, percent; a
        print is off by tenths of a millimetre, a scan in metres or inches by
        a factor, %.
    sequence_max_motion_mm : float
        A sequence whose frames' registrations put the pattern's centre
        farther than this from the temporal-median frame's gets a note that
        the fixture or camera may have moved (the temporal noise then holds
        the motion), mm. Registration jitter from depth noise is a few
        hundredths of a millimetre at 610 mm.
    """

    chordal_deviation_mm: float = 0.01
    mesher_deflection_mm: float = 0.004
    mesher_angular_deflection_rad: float = 0.2
    geometry_agreement_mm: float = 0.01
    min_feature_thickness_mm: float = 0.8
    min_marker_clearance_mm: float = 1.0
    registration_max_rms_mm: float = 2.0
    crop_tolerance_mm: float = 3.0
    density_tolerance_mm: float = 2.0
    min_markers: int = 3
    corner_plane_min_samples: int = 30
    corner_plane_inlier_mm: float = 1.0
    registration_outlier_mm: float = 1.0
    pnp_max_reprojection_px: float = 2.0
    facing_margin_deg: float = 1.0
    max_unsupported_overhang_mm2: float = 1.0
    visibility_ray_pitch_mm: float = 0.25
    plan_min_marker_px: float = 20.0
    temporal_min_valid_frames: int = 3
    temporal_min_valid_fraction: float = 0.5
    fit_min_points: int = 30
    fit_form_exclusion_fraction: float = 0.003
    fit_min_arc_deg: float = 20.0
    fit_normal_tolerance_deg: float = 10.0
    fit_edge_margin_mm: float = 1.0
    resolved_size_error_fraction: float = 0.2
    absolute_outlier_mads: float = 4.0
    absolute_outlier_floor_mm: float = 1.0
    pnp_corner_floor_px: float = 0.1
    absolute_max_se_pct: float = 0.25
    dqt_edge_margin_mm: float = 2.0
    dqt_sticker_margin_mm: float = 5.0
    scan_max_residual_mm: float = 0.5
    scan_min_coverage: float = 0.9
    scan_size_tolerance_pct: float = 2.0
    sequence_max_motion_mm: float = 1.0


DEFAULT_TOLERANCES = Tolerances()
