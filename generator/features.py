"""Labelled features of a test pattern, and how they move.

A feature is one cylinder, sphere, plate or custom solid of the pattern. It
carries a stable ``label`` (``"cyl-r3"``), a ``kind`` and its analytic
``params`` (units in their names), so that metrics can be reported per
feature and tests can compare the mesh against the exact surface.

Parameters by kind (all in the fixture frame, mm):

``cylinder``
    ``center_mm`` (3, middle of the axis), ``axis`` (3, unit), ``radius_mm``,
    ``length_mm``.
``sphere``
    ``center_mm`` (3), ``radius_mm``.
``plate``
    ``center_mm`` (3, centre of the face toward the camera), ``normal`` (3,
    unit, that face's normal), ``size_mm`` (2), ``thickness_mm``,
    ``angle_deg`` (turn about +y from flat).
``box``
    ``center_mm`` (3), ``size_mm`` (3), ``axes`` (3 x 3, rows are the box's
    own x, y, z directions).
``cone``
    ``base_center_mm`` (3), ``axis`` (3, unit), ``radius1_mm``, ``radius2_mm``,
    ``height_mm``.
``torus``
    ``center_mm`` (3), ``axis`` (3, unit), ``major_radius_mm``,
    ``minor_radius_mm``.
``mesh``
    ``source`` (file name), ``component`` (index in the file), ``centroid_mm``
    (3, area-weighted surface centroid), ``bbox_min_mm`` and ``bbox_max_mm``
    (3 each), ``area_mm2`` and ``volume_mm3``. Its ``shape`` is a closed
    :class:`trimesh.Trimesh` in the fixture frame, mm, not a BRep.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError

__all__ = ["KINDS", "Feature", "feature_thickness_mm", "is_mesh_feature", "mesh_params", "to_topods",
           "transform_feature"]

# For each kind: which params are points (move with translation and rotation),
# which are directions (rotate only), which are frames (rows rotate), and which
# are lengths that must be positive.
KINDS: dict[str, dict[str, tuple[str, ...]]] = {
    "cylinder": {"points": ("center_mm",), "dirs": ("axis",), "frames": (),
                 "lengths": ("radius_mm", "length_mm")},
    "sphere": {"points": ("center_mm",), "dirs": (), "frames": (), "lengths": ("radius_mm",)},
    "plate": {"points": ("center_mm",), "dirs": ("normal",), "frames": (),
              "lengths": ("size_mm", "thickness_mm")},
    "box": {"points": ("center_mm",), "dirs": (), "frames": ("axes",), "lengths": ("size_mm",)},
    "cone": {"points": ("base_center_mm",), "dirs": ("axis",), "frames": (),
             "lengths": ("height_mm",)},
    "torus": {"points": ("center_mm",), "dirs": ("axis",), "frames": (),
              "lengths": ("major_radius_mm", "minor_radius_mm")},
    "mesh": {"points": (), "dirs": (), "frames": (), "lengths": ()},
}


@dataclass(frozen=True)
class Feature:
    """One labelled solid of a test pattern.

    Attributes
    ----------
    label : str
        Stable, unique name used in metrics (``"cyl-r3"``).
    kind : str
        One of :data:`KINDS`.
    params : mapping
        Analytic parameters of the kind (see the module docstring), mm.
    shape : object
        The solid: a cadquery ``Workplane`` or ``Shape``, a build123d shape,
        or an OCP ``TopoDS_Shape``, in the fixture frame, mm.
    """

    label: str
    kind: str
    params: Mapping[str, Any]
    shape: Any = field(repr=False, compare=False)

    def json_params(self) -> dict[str, Any]:
        """``params`` as plain JSON values (lists, floats)."""
        return {k: _jsonable(v) for k, v in self.params.items()}

    def problems(self) -> list[str]:
        """What is wrong with the label, kind or parameters; empty if fine."""
        out = []
        if not isinstance(self.label, str) or not self.label or any(c.isspace() for c in self.label):
            out.append(f"feature label {self.label!r} must be a non-empty word without spaces")
        spec = KINDS.get(self.kind)
        if spec is None:
            return [*out, f"feature {self.label}: unknown kind {self.kind!r}; known: {', '.join(KINDS)}"]
        for key in spec["points"] + spec["dirs"] + spec["frames"] + spec["lengths"]:
            if key not in self.params:
                out.append(f"feature {self.label}: {self.kind} needs parameter {key}")
        for key in spec["lengths"]:
            if key in self.params:
                vals = np.atleast_1d(np.asarray(self.params[key], dtype=float))
                if not np.all(np.isfinite(vals)) or np.any(vals <= 0):
                    out.append(f"feature {self.label}: {key} = {_jsonable(self.params[key])} must be positive")
        return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.floating | float):
        f = float(v)
        return 0.0 if f == 0 else round(f, 9)
    if isinstance(v, np.integer):
        return int(v)
    return v


def is_mesh_feature(f: Feature) -> bool:
    """True for a feature given as a triangle mesh (kind ``mesh``) rather than a BRep solid."""
    import trimesh

    return isinstance(f.shape, trimesh.Trimesh)


def mesh_params(mesh: Any, source: str, component: int) -> dict[str, Any]:
    """The descriptive ``params`` of a ``mesh`` feature, from its triangles.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The component, closed, in the fixture frame, mm.
    source : str
        File name it came from.
    component : int
        Its index among the file's connected components.
    """
    areas = np.asarray(mesh.area_faces)
    centroid = (np.asarray(mesh.triangles_center) * areas[:, None]).sum(axis=0) / max(areas.sum(), 1e-300)
    lo, hi = np.asarray(mesh.bounds)
    return {"source": source, "component": int(component), "centroid_mm": _jsonable(centroid),
            "bbox_min_mm": _jsonable(lo), "bbox_max_mm": _jsonable(hi),
            "area_mm2": round(float(areas.sum()), 6), "volume_mm3": round(float(mesh.volume), 6)}


def to_topods(shape: Any) -> Any:
    """The OCP ``TopoDS_Shape`` behind a cadquery, build123d or OCP shape."""
    from OCP.TopoDS import TopoDS_Shape

    if isinstance(shape, TopoDS_Shape):
        return shape
    vals = getattr(shape, "vals", None)
    if callable(vals):  # cadquery Workplane
        solids = [v for v in shape.vals() if hasattr(v, "wrapped")]
        if not solids:
            raise DepthfixError("a feature's Workplane holds no solid")
        if len(solids) == 1:
            return solids[0].wrapped
        import cadquery as cq

        return cq.Compound.makeCompound(solids).wrapped
    wrapped = getattr(shape, "wrapped", None)
    if isinstance(wrapped, TopoDS_Shape):
        return wrapped
    raise DepthfixError(f"feature shape of type {type(shape).__name__} is not a cadquery, build123d or OCP shape")


def feature_thickness_mm(f: Feature) -> float | None:
    """The thinnest dimension implied by a feature's analytic parameters, mm."""
    p = f.params
    if f.kind in ("cylinder", "sphere"):
        return 2 * float(p["radius_mm"])
    if f.kind == "plate":
        return float(p["thickness_mm"])
    if f.kind == "box":
        return float(np.min(p["size_mm"]))
    if f.kind == "torus":
        return 2 * float(p["minor_radius_mm"])
    return None


def transform_feature(f: Feature, rotate_z_deg: float = 0.0, mirror_x: bool = False) -> Feature:
    """A new feature, turned about the fixture's z axis and/or mirrored in x.

    The solid and every point, direction and frame parameter move together,
    so the result is a real new feature (new reference mesh, new metadata).

    Parameters
    ----------
    f : Feature
    rotate_z_deg : float
        Counter-clockwise as seen by the camera (right-handed about +z), degrees.
    mirror_x : bool
        Mirror x -> -x first.

    A mesh feature's triangles move the same way and its params are
    recomputed from them.
    """
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
    from OCP.gp import gp_Ax1, gp_Ax2, gp_Dir, gp_Pnt, gp_Trsf

    a = math.radians(rotate_z_deg)
    c, s = math.cos(a), math.sin(a)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    if mirror_x:
        rot = rot @ np.diag([-1.0, 1.0, 1.0])
    if is_mesh_feature(f):
        mesh = f.shape.copy()
        m4 = np.eye(4)
        m4[:3, :3] = rot
        mesh.apply_transform(m4)  # trimesh reverses the winding of a mirror image
        params = {**dict(f.params), **mesh_params(mesh, str(f.params.get("source", "")),
                                                 int(f.params.get("component", 0)))}
        return Feature(label=f.label, kind=f.kind, params=params, shape=mesh)
    shape = to_topods(f.shape)
    if mirror_x:
        t = gp_Trsf()
        t.SetMirror(gp_Ax2(gp_Pnt(0, 0, 0), gp_Dir(1, 0, 0)))
        shape = BRepBuilderAPI_Transform(shape, t, True).Shape()
    if rotate_z_deg:
        t = gp_Trsf()
        t.SetRotation(gp_Ax1(gp_Pnt(0, 0, 0), gp_Dir(0, 0, 1)), a)
        shape = BRepBuilderAPI_Transform(shape, t, True).Shape()
    spec = KINDS[f.kind]
    params = dict(f.params)
    for key in spec["points"] + spec["dirs"]:
        params[key] = _jsonable(rot @ np.asarray(params[key], dtype=float))
    for key in spec["frames"]:
        params[key] = _jsonable((rot @ np.asarray(params[key], dtype=float).T).T)
    if mirror_x and "angle_deg" in params:  # a mirrored turn is a turn the other way
        params["angle_deg"] = -float(params["angle_deg"])
    return Feature(label=f.label, kind=f.kind, params=params, shape=shape)
