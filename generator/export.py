"""Mesh and CAD file writers for the bundle, all byte-for-byte reproducible.

- ``reference.ply``: binary PLY via trimesh. Each face carries its label three
  ways: the int property ``feature`` (what :mod:`depthfix.bundle` reads), a
  float ``quality`` of the same value (the one property name MeshLab keeps) and
  an RGB colour by part or feature (the colours of ``preview.png``). Vertices
  are split where faces of different labels meet, so every vertex belongs to
  one label and carries the same ``feature``, ``quality`` and colour: viewers
  that drop per-face properties (CloudCompare 2.11 keeps only per-vertex ones)
  still show and filter the labels. Coordinates are unchanged (float32, mm).
- ``pattern.stl``: binary STL via trimesh.
- ``pattern.3mf``: via lib3mf (the 3MF Consortium's library), unit millimetre,
  with UUIDs derived from the content instead of random ones.
- ``fixture.step``: every part via a cadquery ``Assembly``, with the header's
  timestamp fixed so the same parts give the same file.
"""

from __future__ import annotations

import ctypes
import hashlib
import re
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

__all__ = ["split_by_label", "write_3mf", "write_reference_ply", "write_step", "write_stl"]

# Namespace for content-derived 3MF UUIDs (any fixed UUID serves).
_UUID_NAMESPACE = uuid.UUID("8f0c5d8e-3a52-4c3e-9a53-6d6570746866")
# STEP headers carry a creation time; a fixed one keeps the file reproducible.
_STEP_TIMESTAMP = "2000-01-01T00:00:00"


def split_by_label(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Duplicate the vertices shared by faces of different labels.

    Parameters
    ----------
    vertices : (n, 3) float, mm
    faces : (m, 3) int
    labels : (m,) int

    Returns
    -------
    vertices : (n', 3) float, mm
        Ordered by label, then by original index (deterministic).
    faces : (m, 3) int
        The same faces, in the same order, on the new vertices.
    vertex_labels : (n',) int
        The one label of each new vertex.

    >>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    >>> f = np.array([[0, 1, 2], [1, 3, 2]])
    >>> nv, nf, vl = split_by_label(v, f, np.array([5, 7]))
    >>> len(nv), nf.tolist(), vl.tolist()
    (6, [[0, 1, 2], [3, 5, 4]], [5, 5, 5, 7, 7, 7])
    """
    n = len(vertices)
    lab = np.asarray(labels, dtype=np.int64)
    key = np.repeat(lab - lab.min(initial=0), 3) * n + np.asarray(faces, dtype=np.int64).ravel()
    uniq, inverse = np.unique(key, return_inverse=True)
    return (np.asarray(vertices)[uniq % n], inverse.reshape(-1, 3),
            uniq // n + lab.min(initial=0))


def write_reference_ply(mesh: trimesh.Trimesh, labels: np.ndarray, path: Path,
                        colors: dict[int, tuple[int, int, int]]) -> None:
    """Write the reference mesh with its labels on every face and vertex, mm.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The assembly in the fixture frame, mm.
    labels : (m,) int
        Each face's label.
    path : Path
    colors : dict
        ``{label: (r, g, b)}``, 8-bit; labels without one are grey.
    """
    verts, faces, vertex_labels = split_by_label(mesh.vertices, mesh.faces, labels)
    face_labels = np.asarray(labels, dtype=np.int32)
    table = np.full((int(max(face_labels.max(initial=0), max(colors, default=0))) + 1, 3), 128, dtype=np.uint8)
    for label, rgb in colors.items():
        table[label] = rgb
    out = trimesh.Trimesh(verts, faces, process=False)
    rgba = np.column_stack((table[vertex_labels], np.full(len(verts), 255, dtype=np.uint8)))
    out.visual = trimesh.visual.ColorVisuals(out, vertex_colors=rgba)
    out.vertex_attributes["quality"] = vertex_labels.astype(np.float32)
    out.vertex_attributes["feature"] = vertex_labels.astype(np.int32)
    out.face_attributes["feature"] = face_labels
    out.face_attributes["quality"] = face_labels.astype(np.float32)
    for i, channel in enumerate(("red", "green", "blue")):
        out.face_attributes[channel] = table[face_labels, i]
    path.write_bytes(trimesh.exchange.ply.export_ply(out, encoding="binary", include_attributes=True))


def write_stl(mesh: trimesh.Trimesh, path: Path) -> None:
    """Write a binary STL, mm."""
    path.write_bytes(trimesh.exchange.stl.export_stl(mesh))


def _set_geometry(wrapper: Any, obj: Any, verts: np.ndarray, tris: np.ndarray) -> None:
    """``obj.SetGeometry`` of (n, 3) float32 vertices and (m, 3) uint32 triangles, without a Python object each.

    lib3mf's ``SetGeometry`` takes lists of ``Position`` and ``Triangle`` structures and copies them
    into ctypes arrays one by one: ``write_3mf`` of the spheres pattern (69 255 vertices) took 1.05 s of
    CPU that way, and takes 0.12 s this way. Both structures are packed (``_pack_ = 1``: 12 bytes,
    three float32 or three uint32), so the C call that ``SetGeometry`` makes is given the arrays' own
    memory instead: the same bytes (the files are byte-identical), checked by lib3mf's own error check.
    A lib3mf whose structures were of another size would fail in ``from_buffer``, not write a wrong file.
    """
    import lib3mf

    positions = (lib3mf.Position * len(verts)).from_buffer(verts)
    triangles = (lib3mf.Triangle * len(tris)).from_buffer(tris)
    wrapper.checkError(obj, wrapper.lib.lib3mf_meshobject_setgeometry(
        obj._handle, ctypes.c_uint64(len(verts)), positions, ctypes.c_uint64(len(tris)), triangles))


def write_3mf(mesh: trimesh.Trimesh, path: Path, name: str) -> None:
    """Write a single-object 3MF, unit millimetre, reproducibly.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Watertight body in the print frame, mm.
    path : Path
    name : str
        Object name shown by slicers.
    """
    import lib3mf

    wrapper = lib3mf.get_wrapper()
    model = wrapper.CreateModel()
    model.SetUnit(lib3mf.ModelUnit.MilliMeter)
    obj = model.AddMeshObject()
    obj.SetName(name)
    verts = np.array(mesh.vertices, dtype=np.float32, order="C")  # copies: lib3mf is handed their memory
    tris = np.array(mesh.faces, dtype=np.uint32, order="C")
    digest = uuid.uuid5(_UUID_NAMESPACE, name + hashlib.sha256(verts.tobytes() + tris.tobytes()).hexdigest())
    _set_geometry(wrapper, obj, verts, tris)
    obj.SetUUID(str(uuid.uuid5(digest, "object")))
    item = model.AddBuildItem(obj, wrapper.GetIdentityTransform())
    item.SetUUID(str(uuid.uuid5(digest, "item")))
    model.SetBuildUUID(str(uuid.uuid5(digest, "build")))
    model.QueryWriter("3mf").WriteToFile(str(path))


def write_step(parts: list[tuple[str, object]], path: Path) -> None:
    """Write every part into one STEP file as a named assembly, mm.

    Colours are left out: OCCT writes their styled items in an order that
    changes from run to run, and a reproducible file matters more.

    Parameters
    ----------
    parts : list of (name, TopoDS_Shape)
        Part name and solid in the fixture frame.
    path : Path
    """
    import cadquery as cq

    assy = cq.Assembly(name="fixture")
    for name, shape in parts:
        assy.add(cq.Shape.cast(shape), name=name)
    tmp = path.with_suffix(".tmp.step")
    assy.export(str(tmp), "STEP")
    text = tmp.read_text(encoding="utf-8")
    tmp.unlink()
    text = re.sub(r"FILE_NAME\('([^']*)','[^']*'", lambda m: f"FILE_NAME('{path.name}','{_STEP_TIMESTAMP}'",
                  text, count=1)
    # Assembly-usage ids come from a process-wide counter; number them per file instead.
    counter = iter(range(1, 1 << 30))
    nauo = "NEXT_ASSEMBLY_USAGE_OCCURRENCE"
    text = re.sub(rf"{nauo}\('\d+'", lambda m: f"{nauo}('{next(counter)}'", text)
    path.write_text(text, encoding="utf-8")
