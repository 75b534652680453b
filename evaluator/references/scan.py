"""A metrology scan of the printed part as the reference that distances are measured to.

A print is off by about 0.1 mm; a scan of it (structured light, CMM, CT)
knows by how much, everywhere.

``--reference SCAN.stl|.ply`` (:func:`read_scan`, :func:`register_scan`)
    A metrology scan of the printed part (pattern plate and pattern). It is
    registered to the nominal part of the reference mesh. ICP runs first from
    the scan's own frame; when that does not land within
    ``Tolerances.scan_max_residual_mm``, a coarse alignment matches the
    principal axes of surface samples of both under each of the four proper
    axis flips, each refined by ``trimesh.registration.icp`` (point to point,
    on the samples). The ICP is point-to-plane with libigl (an ``igl.AABB``
    tree for the closest points, ``igl.rigid_alignment`` for each step) on a
    fixed, seeded sample of the scan's surface, until a step moves no sample
    by more than 1e-6 mm (at most 50 steps). A scan differs from the drawing
    by what the print got wrong (a sphere 0.2 mm large, a feature 0.5 mm
    out), and ICP on the whole part spreads those errors into the pose (the
    spheres 0.2 mm large of issue 10's acceptance moved their part 0.06 mm
    sideways and 0.03 mm back). So the pose is then refined on the **datum**
    alone, as a CMM aligns a part to its datum features (point to plane with
    a free uniform offset, so a plate printed uniformly fat is not taken for
    a move): the samples whose nearest nominal face is the
    pattern plate's (the flat plate every feature stands on) and whose
    normal agrees with that face's within ``_DATUM_DEG`` (which leaves out
    the foot of a feature next to the plate). A bundle without a pattern
    plate is registered on every sample. The residual (signed distances of
    all samples to the nominal part) is reported, with the datum's; above
    ``scan_max_residual_mm`` the scan is refused with its residual.
    :meth:`ScanReference.reference_mesh` is then the nominal backplate with
    the scan in place of the printed part, each scan face labelled with the
    feature of its nearest nominal face, for
    distances to be measured to.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.errors import DepthfixError
from depthfix.hashing import sha256_file
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.published import parse_ply_header
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

if TYPE_CHECKING:
    import trimesh

__all__ = ["ScanReference", "printed_part_labels", "read_scan", "register_scan"]

_ICP_STEPS = 50
_ICP_STOP_MM = 1e-6  # ICP stops when a step moves no sample by more than this
_DATUM_DEG = 30.0  # a datum sample's normal is within this of its nominal face's
_FACING_Z = 0.1  # a nominal sample faces the camera (+z) when its normal's z exceeds this
_UNITS = (("metres", 0.001), ("centimetres", 0.1), ("inches", 1 / 25.4))
"""A scan whose size is the nominal's times one of these was exported in that unit."""


def read_scan(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> trimesh.Trimesh:
    """Read a scanned mesh (binary or ASCII STL, or PLY with faces), sizes checked from the header first.

    Raises
    ------
    DepthfixError
        A missing or unreadable file, too many triangles or vertices, no
        faces (a point cloud cannot be measured to), or non-finite vertices.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise DepthfixError(f"reference scan {path} not found")
    suffix = path.suffix.lower()
    if suffix not in (".stl", ".ply"):
        raise DepthfixError(f"reference scan {path.name} must be an .stl or .ply mesh")
    with path.open("rb") as fh:
        head = fh.read(1 << 16)
    size = path.stat().st_size
    about = ""
    if suffix == ".ply":
        _, elements, _ = parse_ply_header(path, head, limits)
        faces = next((c for name, c, _ in elements if name == "face"), 0)
        if faces == 0:
            raise DepthfixError(f"reference scan {path.name} has no faces",
                                hint="export the scan as a triangle mesh, not a point cloud")
    elif not head.lstrip().lower().startswith(b"solid") or b"facet" not in head[:1024]:
        if size < 84:
            raise DepthfixError(f"reference scan {path.name} is not an STL file (too short)")
        faces = struct.unpack("<I", head[80:84])[0]
        if size != 84 + 50 * faces:
            raise DepthfixError(f"reference scan {path.name}: its header declares {faces} triangles but the "
                                f"file holds {(size - 84) / 50:g}")
    else:
        faces, about = size // 100, "about "  # an ASCII facet takes over 100 bytes; checked again after loading
    if faces > limits.max_mesh_triangles:
        raise DepthfixError(f"reference scan {path.name} has {about}{faces:,} triangles; at most "
                            f"{limits.max_mesh_triangles:,} triangles", hint="decimate the scan (0.05 mm is plenty)")
    try:
        mesh = trimesh.load_mesh(path, process=False)  # processing would drop non-finite vertices silently
    except Exception as exc:  # trimesh raises many types for malformed files
        raise DepthfixError(f"cannot read reference scan {path.name}: {type(exc).__name__}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise DepthfixError(f"reference scan {path.name} holds no triangles")
    if len(mesh.faces) > limits.max_mesh_triangles:
        raise DepthfixError(f"reference scan {path.name} has {len(mesh.faces):,} triangles; at most "
                            f"{limits.max_mesh_triangles:,} triangles")
    bad = ~np.isfinite(mesh.vertices).all(axis=1)
    if bad.any():
        raise DepthfixError(f"reference scan {path.name} has {int(bad.sum()):,} vertices with non-finite "
                            f"coordinates (vertex {int(np.flatnonzero(bad)[0])}: {mesh.vertices[bad][0].tolist()})",
                            hint="export the scan again from the scanner's software; a mesh with holes is "
                                 "no reference")
    mesh.process()
    return mesh


@dataclass(frozen=True, eq=False)
class ScanReference:
    """A scan registered to the nominal printed part.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The scan in the fixture frame, mm; ``face_attributes["feature"]``
        holds each face's label (from its nearest nominal face).
    transform : (4, 4) float
        Scan frame to fixture frame.
    residual_rms_mm, residual_mean_mm, residual_p95_abs_mm : float, mm
        Signed distances of the surface samples to the nominal part (+ outside).
    datum_rms_mm : float, mm
        The RMS of those distances over the datum samples (the pattern
        plate's), which the pose was refined on.
    samples : int
    datum_samples : int
    iterations : int
        Point-to-plane ICP steps.
    coarse : str
        ``"none"`` (already aligned) or ``"principal axes"``.
    nominal_rms_mm : float, mm
        The other way round: the RMS distance of the nominal pattern's
        camera-facing surface samples to the registered scan.
    coverage : float
        The share of those samples within ``scan_max_residual_mm`` of the scan.
    size_ratio : float
        The scan's oriented extent over the nominal part's.
    source : str
        The file, when read from one.
    sha256 : str or None
    """

    mesh: trimesh.Trimesh = field(repr=False)
    transform: np.ndarray = field(repr=False)
    residual_rms_mm: float
    residual_mean_mm: float
    residual_p95_abs_mm: float
    datum_rms_mm: float
    samples: int
    datum_samples: int
    iterations: int
    coarse: str
    nominal_rms_mm: float = math.nan
    coverage: float = math.nan
    size_ratio: float = math.nan
    source: str = ""
    sha256: str | None = None

    def to_json(self) -> dict[str, Any]:
        """What ``result.json`` records of the registration."""
        return {"source": self.source, "sha256": self.sha256, "triangles": len(self.mesh.faces),
                "transform": np.round(self.transform, 10).tolist(), "residual_rms_mm": self.residual_rms_mm,
                "residual_mean_mm": self.residual_mean_mm, "residual_p95_abs_mm": self.residual_p95_abs_mm,
                "datum_rms_mm": self.datum_rms_mm, "datum_samples": self.datum_samples, "samples": self.samples,
                "iterations": self.iterations, "coarse": self.coarse, "nominal_rms_mm": self.nominal_rms_mm,
                "coverage": self.coverage, "size_ratio": self.size_ratio,
                "method": "point-to-plane ICP (libigl) on the whole part, then on the datum (the pattern plate); "
                          "coarse: principal axes + trimesh.registration.icp"}

    def reference_mesh(self, bundle: Bundle) -> tuple[trimesh.Trimesh, np.ndarray]:
        """The nominal backplate and markers with the scan in place of the printed part.

        Returns
        -------
        mesh : trimesh.Trimesh
        labels : (m,) int
            Face labels (the bundle's).
        """
        import trimesh

        keep = ~np.isin(bundle.face_labels, printed_part_labels(bundle))
        rest = bundle.reference.submesh([np.flatnonzero(keep)], append=True, repair=False)
        mesh = trimesh.util.concatenate([rest, self.mesh])
        labels = np.concatenate([bundle.face_labels[keep], self.mesh.face_attributes["feature"]])
        mesh.face_attributes["feature"] = labels
        return mesh, labels


def printed_part_labels(bundle: Bundle) -> np.ndarray:
    """(k,) int: the face labels of the printed part (the pattern plate and every feature)."""
    labs = [f.face_label for f in bundle.features]
    if "pattern-plate" in bundle.parts:
        labs.append(bundle.parts["pattern-plate"])
    return np.array(sorted(set(labs)), dtype=np.int64)


def _extent(mesh: trimesh.Trimesh) -> np.ndarray:
    """(2,) float, mm: the two largest sides of the mesh's oriented bounding box (the plate's width and height)."""
    return np.sort(np.asarray(mesh.bounding_box_oriented.primitive.extents, dtype=float))[1:]


def _check_size(scan: trimesh.Trimesh, part: trimesh.Trimesh, tolerances: Tolerances) -> float:
    """The scan's size over the nominal part's; refuse another unit, or a scan larger than the part."""
    nominal = _extent(part)
    seen = _extent(scan)
    ratio = float(np.sqrt(np.prod(seen / nominal)))
    tol = tolerances.scan_size_tolerance_pct / 100.0
    what = (f"the reference scan is {seen[1]:.4g} x {seen[0]:.4g} units but the nominal part is {nominal[1]:.4g} x "
            f"{nominal[0]:.4g} mm ({ratio:.4g} times its size)")
    for unit, factor in _UNITS:
        if abs(ratio / factor - 1.0) <= tol:
            raise DepthfixError(f"{what}: the scan is in {unit}",
                                hint=f"export the scan in millimetres (scale it by {1 / factor:g})")
    if ratio > 1.0 + tol:
        raise DepthfixError(f"{what}: more than {tolerances.scan_size_tolerance_pct:g} % larger",
                            hint="is it a scan of this fixture's printed pattern plate alone, in millimetres?")
    return ratio


def _coverage(moved: trimesh.Trimesh, part: trimesh.Trimesh, samples: int, seed: int, ratio: float,
              tolerances: Tolerances) -> tuple[float, float]:
    """Nominal to scan: the RMS distance of the nominal's camera-facing samples to the scan, and the share covered.

    Raises
    ------
    DepthfixError
        When the share within ``scan_max_residual_mm`` is below
        ``scan_min_coverage``, the RMS exceeds ``scan_max_residual_mm``, or
        the scan covers the part yet differs from its size by more than
        ``scan_size_tolerance_pct``.
    """
    import igl
    import trimesh  # a scan is rare: its libraries are imported when one is read

    limit, min_coverage = tolerances.scan_max_residual_mm, tolerances.scan_min_coverage
    pts, face = trimesh.sample.sample_surface(part, samples, seed=seed + 2)
    facing = np.asarray(part.face_normals)[face][:, 2] > _FACING_Z
    x = np.ascontiguousarray(np.asarray(pts, dtype=np.float64)[facing])
    tree = igl.AABB()
    v = np.ascontiguousarray(moved.vertices, dtype=np.float64)
    f = np.ascontiguousarray(moved.faces, dtype=np.int64)
    tree.init(v, f)
    d = np.sqrt(np.maximum(np.asarray(tree.squared_distance(v, f, x)[0]), 0.0))
    covered = float(np.mean(d <= limit))
    rms = math.sqrt(float(np.mean(d**2)))
    if covered < min_coverage:
        raise DepthfixError(f"the reference scan covers {100 * covered:.1f} % of the nominal pattern's camera-facing "
                            f"surface (within {limit:g} mm), less than {100 * min_coverage:g} %; the nominal lies "
                            f"{rms:.3g} mm RMS from it", hint="scan the whole pattern plate with every feature")
    if rms > limit:
        raise DepthfixError(f"the nominal pattern lies {rms:.3f} mm RMS from the reference scan, more than {limit:g} "
                            "mm", hint="is it a scan of this fixture's printed pattern plate, in millimetres?")
    tol = tolerances.scan_size_tolerance_pct
    if abs(ratio - 1.0) * 100 > tol:
        raise DepthfixError(f"the reference scan is {ratio:.4g} times the nominal part's size (more than {tol:g} % "
                            "off)", hint="export the scan in millimetres, at the scanner's calibrated scale")
    return rms, covered


def _apply(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[:3, :3].T + m[:3, 3]


def _coarse(scan_pts: np.ndarray, part_pts: np.ndarray) -> np.ndarray:
    """Principal axes of both samples matched under each proper axis flip, refined by trimesh's ICP."""
    import trimesh

    def frame(p: np.ndarray) -> np.ndarray:
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        if np.linalg.det(vt) < 0:
            vt[2] = -vt[2]
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = vt, -vt @ c  # to the principal frame
        return m
    a, b = frame(scan_pts), frame(part_pts)
    best, cost_best = np.eye(4), np.inf
    for flip in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
        start = np.linalg.inv(b) @ np.diag([*flip, 1.0]) @ a
        m, _, cost = trimesh.registration.icp(scan_pts, part_pts, initial=start, threshold=1e-9, max_iterations=30,
                                              reflection=False, scale=False)
        if cost < cost_best:
            best, cost_best = np.asarray(m, dtype=float), cost
    return best


def _offset_step(x: np.ndarray, closest: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """One point-to-plane step with a free uniform normal offset (4 x 4, the offset discarded).

    Minimises ``sum((n . (x + w x x + t - c) - delta)^2)`` over the small
    rotation ``w``, the translation ``t`` and the offset ``delta``: a part
    printed uniformly fat or thin (``delta``) is then not taken for a move.
    """
    a = np.column_stack([np.cross(x, normals), normals, -np.ones(len(x))])
    b = -np.einsum("ij,ij->i", x - closest, normals)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    w, t = sol[:3], sol[3:6]
    angle = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    rot = np.eye(3) + (k if angle == 0.0 else (math.sin(angle) * k + (1 - math.cos(angle)) * k @ k / angle) / angle)
    step = np.eye(4)
    step[:3, :3], step[:3, 3] = rot, t
    return step


class _ScanFit:
    """The scan's surface samples and the nominal part's distance queries, for ICP (see :func:`register_scan`)."""

    def __init__(self, scan: trimesh.Trimesh, part: trimesh.Trimesh, part_labels: np.ndarray, plate: int | None,
                 samples: int, seed: int) -> None:
        self.part_labels = part_labels
        self.plate = plate
        self.vy = np.ascontiguousarray(part.vertices, dtype=np.float64)
        self.fy = np.ascontiguousarray(part.faces, dtype=np.int64)
        self.normals_y = np.asarray(part.face_normals, dtype=np.float64)
        import igl

        self.tree = igl.AABB()
        self.tree.init(self.vy, self.fy)
        import trimesh

        sampled, sample_face = trimesh.sample.sample_surface(scan, samples, seed=seed)
        self.pts = np.asarray(sampled, dtype=np.float64)
        self.pts_normals = np.asarray(scan.face_normals, dtype=np.float64)[sample_face]
        self.cos_datum = math.cos(math.radians(_DATUM_DEG))

    def query(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Squared distance, nearest face and closest point on the nominal part of each of ``x``."""
        sq, face, closest = self.tree.squared_distance(self.vy, self.fy, np.ascontiguousarray(x))
        return np.asarray(sq), np.asarray(face, dtype=np.int64), np.asarray(closest)

    def datum(self, m: np.ndarray, face: np.ndarray) -> np.ndarray:
        """(n,) bool: the samples on the datum (all when the bundle has no pattern plate)."""
        if self.plate is None:
            return np.ones(len(self.pts), dtype=bool)
        agree = np.einsum("ij,ij->i", self.pts_normals @ m[:3, :3].T, self.normals_y[face]) >= self.cos_datum
        return (self.part_labels[face] == self.plate) & agree

    def icp(self, m: np.ndarray, on_datum: bool = False) -> tuple[np.ndarray, int]:
        """Point-to-plane ICP from ``m`` (on the datum alone: offsets only); the transform and its steps."""
        import igl

        steps = 0
        for _ in range(_ICP_STEPS):
            steps += 1
            x = _apply(m, self.pts)
            _, face, closest = self.query(x)
            step = np.eye(4)
            if on_datum:
                use = self.datum(m, face)
                if int(np.count_nonzero(use)) < 7:
                    break
                step = _offset_step(x[use], closest[use], self.normals_y[face][use])
            else:
                r, t = igl.rigid_alignment(x, closest, self.normals_y[face])
                step[:3, :3], step[:3, 3] = r.T, np.asarray(t).reshape(3)  # igl: x R + t
            m = step @ m
            if float(np.abs(_apply(step, x) - x).max()) < _ICP_STOP_MM:
                break
        return m, steps

    def residual(self, m: np.ndarray) -> np.ndarray:
        """(n,) float, mm: the signed distance of each sample, moved by ``m``, to the nominal part."""
        x = _apply(m, self.pts)
        sq, face, closest = self.query(x)
        side = np.einsum("ij,ij->i", x - closest, self.normals_y[face])
        return np.sqrt(np.maximum(sq, 0.0)) * np.where(side < 0, -1.0, 1.0)


def register_scan(scan: trimesh.Trimesh, bundle: Bundle, *, initial: np.ndarray | None = None,
                  samples: int = 3000, seed: int = 0, source: str | Path | None = None,
                  tolerances: Tolerances = DEFAULT_TOLERANCES) -> ScanReference:
    """Register a scan of the printed part to the bundle's nominal part (see the module docstring).

    Parameters
    ----------
    scan : trimesh.Trimesh
        In any frame, mm.
    bundle : Bundle
    initial : (4, 4) float, optional
        A starting scan-to-fixture transform; default: identity if that is
        already close, else the principal-axes coarse alignment.
    samples : int
        Surface samples of the scan used by ICP and the residual.
    seed : int
        Seed of the sampling (recorded by the caller).
    source : path, optional
        The scan's file, recorded with its hash.
    tolerances : Tolerances
        ``scan_max_residual_mm``.

    Raises
    ------
    DepthfixError
        A scan in metres, centimetres or inches, or larger than the part by
        more than ``scan_size_tolerance_pct``; a registered residual RMS above
        ``scan_max_residual_mm`` either way (scan to nominal, nominal to
        scan); less than ``scan_min_coverage`` of the nominal's camera-facing
        surface covered; or a size that differs by more than
        ``scan_size_tolerance_pct``.
    """
    import trimesh

    part_sel = np.isin(bundle.face_labels, printed_part_labels(bundle))
    part = bundle.reference.submesh([np.flatnonzero(part_sel)], append=True, repair=False)
    ratio = _check_size(scan, part, tolerances)
    fit = _ScanFit(scan, part, bundle.face_labels[part_sel], bundle.parts.get("pattern-plate"), samples, seed)
    pts, part_labels = fit.pts, fit.part_labels
    limit = tolerances.scan_max_residual_mm
    query, datum, icp, residual = fit.query, fit.datum, fit.icp, fit.residual

    coarse = "none"
    m, steps = icp(np.eye(4) if initial is None else np.asarray(initial, dtype=float))
    res = residual(m)
    if initial is None and math.sqrt(float(np.mean(res**2))) > limit:
        part_pts = np.asarray(trimesh.sample.sample_surface(part, samples, seed=seed + 1)[0], dtype=np.float64)
        m2, steps2 = icp(_coarse(pts, part_pts))
        res2 = residual(m2)
        if np.mean(res2**2) < np.mean(res**2):
            m, steps, res, coarse = m2, steps2, res2, "principal axes"
    rms = math.sqrt(float(np.mean(res**2)))
    if rms <= limit:
        m, more = icp(m, on_datum=True)
        steps += more
        res = residual(m)
        rms = math.sqrt(float(np.mean(res**2)))
    if not rms <= limit:
        size = "" if abs(ratio - 1.0) * 100 <= tolerances.scan_size_tolerance_pct else f" (its size is {ratio:.4g} " \
            "times the nominal part's)"
        raise DepthfixError(f"the reference scan does not register to fixture {bundle.name!r}: residual RMS "
                            f"{rms:.3f} mm after ICP exceeds {limit:g} mm{size}",
                            hint="is it a scan of this fixture's printed pattern plate, in millimetres?")
    moved = scan.copy()
    moved.apply_transform(m)
    back_rms, covered = _coverage(moved, part, samples, seed, ratio, tolerances)
    _, nearest, _ = query(np.asarray(moved.triangles_center, dtype=np.float64))
    moved.face_attributes["feature"] = part_labels[nearest]
    on = datum(m, query(_apply(m, pts))[1])
    return ScanReference(mesh=moved, transform=m, residual_rms_mm=rms, residual_mean_mm=float(np.mean(res)),
                         residual_p95_abs_mm=float(np.percentile(np.abs(res), 95)),
                         datum_rms_mm=math.sqrt(float(np.mean(res[on] ** 2))) if on.any() else math.nan,
                         datum_samples=int(np.count_nonzero(on)), samples=len(pts),
                         iterations=steps, coarse=coarse, nominal_rms_mm=back_rms, coverage=covered,
                         size_ratio=ratio, source="" if source is None else str(source),
                         sha256=None if source is None else sha256_file(Path(source)))
