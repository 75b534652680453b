"""Mesh and CAD file writers for the bundle, all byte-for-byte reproducible.

- ``reference.ply``: binary PLY via trimesh, with the int face property ``feature``.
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

import numpy as np
import trimesh

__all__ = ["write_3mf", "write_reference_ply", "write_step", "write_stl"]

# Namespace for content-derived 3MF UUIDs (any fixed UUID serves).
_UUID_NAMESPACE = uuid.UUID("8f0c5d8e-3a52-4c3e-9a53-6d6570746866")
# STEP headers carry a creation time; a fixed one keeps the file reproducible.
_STEP_TIMESTAMP = "2000-01-01T00:00:00"


def write_reference_ply(mesh: trimesh.Trimesh, labels: np.ndarray, path: Path) -> None:
    """Write the reference mesh with its (m,) int ``feature`` face property, mm."""
    out = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    out.face_attributes["feature"] = np.asarray(labels, dtype=np.int32)
    path.write_bytes(trimesh.exchange.ply.export_ply(out, encoding="binary", include_attributes=True))


def write_stl(mesh: trimesh.Trimesh, path: Path) -> None:
    """Write a binary STL, mm."""
    path.write_bytes(trimesh.exchange.stl.export_stl(mesh))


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
    verts = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
    tris = np.ascontiguousarray(mesh.faces, dtype=np.uint32)
    digest = uuid.uuid5(_UUID_NAMESPACE, name + hashlib.sha256(verts.tobytes() + tris.tobytes()).hexdigest())
    positions = [lib3mf.Position((ctypes.c_float * 3)(*v)) for v in verts.tolist()]
    triangles = [lib3mf.Triangle((ctypes.c_uint32 * 3)(*t)) for t in tris.tolist()]
    obj.SetGeometry(positions, triangles)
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
