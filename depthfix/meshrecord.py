"""A reference mesh as plain arrays, and the light reader of depthfix's own ``reference.ply``.

The evaluator needs a reference mesh's vertices, faces, face labels, face
normals, face areas and bounds, and an Embree scene to cast rays at it
(:mod:`depthfix.raycast`); none of that needs trimesh, whose import (SciPy's
spatial module, networkx, Pillow) is most of a command's start-up.
:class:`MeshRecord` holds those arrays, computed exactly as trimesh computes
them (the same float64 operations in the same order, so every figure measured
against it is the same number), and :func:`read_reference_ply` reads the
binary PLY layout the generator writes with NumPy alone, after the header has
been checked. Any other layout (ASCII, big-endian, polygons) gives ``None``, and
:meth:`depthfix.bundle.Bundle.mesh` falls back to trimesh's reader; scans and
every other mesh format stay trimesh's.

>>> import numpy as np
>>> m = MeshRecord(np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [9, 9, 9]]), np.array([[0, 1, 2]]),
...                np.array([7]))
>>> m.face_normals.tolist(), m.area_faces.tolist(), m.bounds.tolist()
([[0.0, -0.0, 1.0]], [2.0], [[0.0, 0.0, 0.0], [2.0, 2.0, 0.0]])
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from depthfix.errors import DepthfixError
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.published import PLY_TYPES, parse_ply_header

if TYPE_CHECKING:
    import trimesh

__all__ = ["MeshRecord", "load_reference_mesh", "load_reference_record", "read_reference_ply"]

_REGENERATE = "regenerate the bundle with depthfix generate (change values with --set)"

_ZERO_NORM = np.finfo(np.float64).resolution * 100
"""Below this a face's cross product has no direction: a zero normal (trimesh's ``tol.zero``)."""

@dataclass(frozen=True, eq=False)
class MeshRecord:
    """A triangle mesh as arrays, with the derived quantities the evaluator reads.

    Attributes
    ----------
    vertices : (n, 3) float, mm
    faces : (m, 3) int
        Vertex indices of each triangle.
    face_labels : (m,) int
        The ``feature`` property of each face.
    cache : dict
        Per-mesh structures built by other modules (the Embree scene of
        :mod:`depthfix.raycast`), kept while the record lives.
    """

    vertices: np.ndarray = field(repr=False)
    faces: np.ndarray = field(repr=False)
    face_labels: np.ndarray = field(repr=False)
    cache: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @functools.cached_property
    def triangles_cross(self) -> np.ndarray:
        """(m, 3) float: ``(v1 - v0) x (v2 - v1)`` of each face."""
        tri = self.vertices[self.faces]
        edges = tri[:, 1:, :] - tri[:, :2, :]
        return np.cross(edges[:, 0], edges[:, 1])

    @functools.cached_property
    def face_normals(self) -> np.ndarray:
        """(m, 3) float: unit normal of each face; zero for a face without area."""
        cross = self.triangles_cross
        norm = np.sqrt(np.dot(cross * cross, [1.0] * 3))
        valid = norm > _ZERO_NORM
        norm[valid] **= -1
        unit = np.zeros((len(cross), 3))
        unit[valid] = (cross * norm.reshape((-1, 1)))[valid]
        return unit

    @functools.cached_property
    def area_faces(self) -> np.ndarray:
        """(m,) float, mm²: area of each face."""
        return np.sqrt((self.triangles_cross ** 2).sum(axis=1)) / 2.0

    @functools.cached_property
    def bounds(self) -> np.ndarray:
        """(2, 3) float, mm: the smallest and largest coordinates of the vertices the faces use."""
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces] = True
        inside = self.vertices[used]
        return np.array([inside.min(axis=0), inside.max(axis=0)])

    @property
    def scale(self) -> float:
        """The diagonal of :attr:`bounds`, mm (1.0 for a mesh without extent)."""
        if len(self.faces) == 0:
            return 1.0
        size = float((np.ptp(self.bounds, axis=0) ** 2).sum() ** 0.5)
        return size if size > 0 else 1.0


def _dtype(props: list[tuple[str, ...]], face: bool) -> np.dtype | None:
    """The little-endian record of one element, or ``None`` where it is not the fixed layout."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for prop in props:
        if prop[0] == "list":
            if not face or len(prop) != 4 or prop[3] != "vertex_indices" or PLY_TYPES[prop[1]] != "u1" \
                    or PLY_TYPES[prop[2]] not in ("i4", "u4"):
                return None
            fields += [("_count", "u1"), ("_indices", "<" + PLY_TYPES[prop[2]], (3,))]
        else:
            fields.append((prop[1], "<" + PLY_TYPES[prop[0]]))
    names = [f[0] for f in fields]
    if len(set(names)) != len(names):
        return None
    return np.dtype(fields)  # type: ignore[arg-type]


def read_reference_ply(data: bytes, fmt: str, elements: list[tuple[str, int, list[tuple[str, ...]]]],
                       offset: int) -> MeshRecord | None:
    """Read the generator's binary ``reference.ply`` layout with NumPy, from a checked header.

    Parameters
    ----------
    data : bytes
        The whole file.
    fmt, elements, offset
        What :func:`depthfix.published.parse_ply_header` found in ``data``.

    Returns
    -------
    MeshRecord or None
        ``None`` unless the file is exactly ``vertex`` (float ``x, y, z`` and
        other scalar properties) then ``face`` (``list uchar int
        vertex_indices`` of three each, an int ``feature`` and other
        scalars), little-endian binary, of exactly the size the header
        promises: the caller then reads it with trimesh.
    """
    if fmt != "binary_little_endian" or [e[0] for e in elements] != ["vertex", "face"]:
        return None
    (_, n_vertices, vertex_props), (_, n_faces, face_props) = elements
    vdt, fdt = _dtype(vertex_props, False), _dtype(face_props, True)
    if vdt is None or fdt is None or any(k not in vdt.names for k in "xyz") or "_indices" not in fdt.names \
            or "feature" not in fdt.names or fdt["feature"].kind not in "iu":
        return None
    if len(data) != offset + n_vertices * vdt.itemsize + n_faces * fdt.itemsize:
        return None
    vertex = np.frombuffer(data, dtype=vdt, count=n_vertices, offset=offset)
    face = np.frombuffer(data, dtype=fdt, count=n_faces, offset=offset + n_vertices * vdt.itemsize)
    if not np.all(face["_count"] == 3):
        return None
    vertices = np.column_stack([vertex["x"], vertex["y"], vertex["z"]]).astype(np.float64)
    return MeshRecord(vertices=vertices, faces=face["_indices"].astype(np.int64),
                      face_labels=face["feature"].astype(np.int64))


def load_reference_record(path: Path, limits: Limits = DEFAULT_LIMITS) -> MeshRecord:
    """Load ``reference.ply`` as a :class:`~depthfix.meshrecord.MeshRecord`, checked as :func:`load_reference_mesh`.

    The generator's binary layout is read with NumPy
    (:func:`depthfix.meshrecord.read_reference_ply`); any other layout with
    trimesh, through :func:`load_reference_mesh`.

    Raises
    ------
    DepthfixError
        As :func:`load_reference_mesh`.
    """
    data = _read_reference(path)
    fmt, elements, offset = parse_ply_header(path, data, limits)
    _check_face_count(path, elements, limits)
    record = read_reference_ply(data, fmt, elements, offset)
    if record is None:
        mesh = load_reference_mesh(path, limits)
        return MeshRecord(vertices=np.asarray(mesh.vertices, dtype=np.float64),
                          faces=np.asarray(mesh.faces, dtype=np.int64), face_labels=mesh.face_attributes["feature"])
    _check_arrays(path, record.vertices, record.faces)
    return record


def _read_reference(path: Path, size: int = -1) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(size)
    except OSError as exc:
        raise DepthfixError(f"cannot read reference mesh {path}: {exc.strerror or exc}") from None


def _check_face_count(path: Path, elements: list[tuple[str, int, list[tuple[str, ...]]]], limits: Limits) -> None:
    counts = {name: n for name, n, _ in elements}
    if counts.get("face", 0) > limits.max_mesh_triangles:
        raise DepthfixError(f"reference mesh {path} has {counts['face']:,} faces; at most "
                            f"{limits.max_mesh_triangles:,}", hint=_REGENERATE)


def _check_arrays(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    if not np.all(np.isfinite(vertices)) or (len(faces) and (int(faces.max()) >= len(vertices)
                                                              or int(faces.min()) < 0)):
        raise DepthfixError(f"reference mesh {path} has non-finite vertices or faces on missing vertices",
                            hint=_REGENERATE)


def load_reference_mesh(path: Path, limits: Limits = DEFAULT_LIMITS) -> trimesh.Trimesh:
    """Load ``reference.ply`` (binary or ASCII) with trimesh, keeping its ``feature`` face property.

    The header is checked first (:func:`depthfix.published.parse_ply_header`:
    element counts are whole numbers within ``limits.max_ply_vertices``; the
    faces within ``limits.max_mesh_triangles``), so a hostile header costs
    nothing.

    Raises
    ------
    DepthfixError
        For an unreadable or malformed file, a header out of bounds, faces
        that are not triangles on existing vertices, non-finite vertices, or
        no ``feature`` face property.
    """
    import trimesh

    _, elements, _ = parse_ply_header(path, _read_reference(path, 64 * 1024), limits)
    _check_face_count(path, elements, limits)
    counts = {name: n for name, n, _ in elements}
    try:
        mesh = trimesh.load_mesh(path, file_type="ply", process=False)
        raw = mesh.metadata.get("_ply_raw", {}).get("face", {}).get("data")
        labels = None if raw is None else raw["feature"]  # a structured array (binary) or a dict (ascii)
    except (KeyError, ValueError, IndexError):
        labels = None
    except Exception as exc:  # trimesh raises many types for malformed files
        raise DepthfixError(f"cannot read reference mesh {path}: {exc}", hint=_REGENERATE) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) != counts.get("face", -1):
        raise DepthfixError(f"reference mesh {path} is not a triangle mesh of {counts.get('face', 0)} faces",
                            hint=_REGENERATE)
    labels = None if labels is None else np.asarray(labels).reshape(-1)
    if labels is None or len(labels) != len(mesh.faces) or labels.dtype.kind not in "iu":
        raise DepthfixError(f"reference mesh {path} has no int 'feature' face property",
                            hint="regenerate the bundle with depthfix generate")
    _check_arrays(path, np.asarray(mesh.vertices), np.asarray(mesh.faces))
    mesh.face_attributes["feature"] = labels.astype(np.int64)
    return mesh
