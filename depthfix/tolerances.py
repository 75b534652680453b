"""The one documented tolerance object.

Every numeric threshold that decides pass, fail or refuse lives here, with its
unit and its reason. Code takes a :class:`Tolerances` (default
:data:`DEFAULT_TOLERANCES`) instead of hard-coding a number.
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
    vertex_on_surface_mm : float
        Mesh vertices must lie this close to the analytic surface, mm.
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
    """

    chordal_deviation_mm: float = 0.01
    mesher_deflection_mm: float = 0.004
    mesher_angular_deflection_rad: float = 0.2
    vertex_on_surface_mm: float = 0.001
    geometry_agreement_mm: float = 0.01
    min_feature_thickness_mm: float = 0.8
    min_marker_clearance_mm: float = 1.0
    registration_max_rms_mm: float = 2.0
    crop_tolerance_mm: float = 3.0
    density_tolerance_mm: float = 2.0


DEFAULT_TOLERANCES = Tolerances()
