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
``siemens-star``
    ``center_mm`` (3, the star's centre on its recessed floor), ``axis`` (3,
    unit), ``sectors`` (N raised ones), ``step_height_mm``, ``phase_deg``
    (the first raised sector's centre line, counter-clockwise from +x about
    the axis), ``outer_radius_mm``, ``inner_radius_mm`` (the central disc).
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

from depthfix.bounds import check_number
from depthfix.errors import DepthfixError, ParameterError
from depthfix.jsonio import plain

__all__ = ["JSON_DIGITS", "KINDS", "MAX_TURN_DEG", "Feature", "check_variant", "feature_thickness_mm",
           "is_mesh_feature", "mesh_params", "to_topods", "transform_feature"]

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
    "siemens-star": {"points": ("center_mm",), "dirs": ("axis",), "frames": (),
                     "lengths": ("step_height_mm", "outer_radius_mm", "inner_radius_mm")},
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
        """``params`` as plain JSON values (lists, floats rounded to 1e-9 mm)."""
        return plain(dict(self.params), JSON_DIGITS)

    def problems(self) -> list[str]:
        """What is wrong with the label, kind or parameters; empty if fine.

        The parameters must be a mapping of JSON values (numbers, text,
        lists), every number finite; points and directions 3 numbers; the
        kind's lengths positive.
        """
        out = []
        if not isinstance(self.label, str) or not self.label or any(c.isspace() for c in self.label):
            out.append(f"feature label {self.label!r} must be a non-empty word without spaces")
        spec = KINDS.get(self.kind) if isinstance(self.kind, str) else None
        if spec is None:
            return [*out, f"feature {self.label}: unknown kind {self.kind!r}; known: {', '.join(KINDS)}"]
        if not isinstance(self.params, Mapping):
            return [*out, f"feature {self.label}: params must be a dict, not {type(self.params).__name__}"]
        try:
            values = plain(dict(self.params))
        except (TypeError, ValueError) as exc:
            return [*out, f"feature {self.label}: params cannot be written to fixture.json ({exc})"]
        if _has_non_finite(self.params):
            out.append(f"feature {self.label}: params hold a NaN or an infinite number")
        for key in spec["points"] + spec["dirs"] + spec["frames"] + spec["lengths"]:
            if key not in self.params:
                out.append(f"feature {self.label}: {self.kind} needs parameter {key}")
        for key in spec["points"] + spec["dirs"]:
            if key in self.params and np.shape(_floats(self.params[key])) != (3,):
                out.append(f"feature {self.label}: {key} must be 3 numbers")
        for key in spec["frames"]:
            if key in self.params and np.shape(_floats(self.params[key])) != (3, 3):
                out.append(f"feature {self.label}: {key} must be 3 x 3 numbers")
        for key in spec["lengths"]:
            if key in self.params:
                vals = np.atleast_1d(_floats(self.params[key]))
                if vals.dtype != float or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
                    out.append(f"feature {self.label}: {key} = {values[key]} must be positive")
        return out


JSON_DIGITS = 9
"""Decimals of the numbers in ``fixture.json`` feature params (1e-9 mm)."""


def _floats(v: Any) -> np.ndarray:
    """``v`` as a float array, or an empty object array when it is not numeric."""
    try:
        return np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return np.array([], dtype=object)


def _has_non_finite(v: Any) -> bool:
    if isinstance(v, Mapping):
        return any(_has_non_finite(x) for x in v.values())
    if isinstance(v, list | tuple | np.ndarray):
        return any(_has_non_finite(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v))
    return isinstance(v, float | np.floating) and not math.isfinite(float(v))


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
    return {"source": source, "component": int(component), "centroid_mm": plain(centroid, JSON_DIGITS),
            "bbox_min_mm": plain(lo, JSON_DIGITS), "bbox_max_mm": plain(hi, JSON_DIGITS),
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


MAX_TURN_DEG = 360.0
"""Largest turn of a variant about z, degrees (either way)."""


def check_variant(rotate_z_deg: Any, mirror_x: Any) -> tuple[float, bool]:
    """A turn and a mirror flag, checked: ``rotate_z_deg`` finite within +-360 degrees, ``mirror_x`` a bool.

    >>> check_variant(90, False)
    (90.0, False)
    >>> check_variant(float("nan"), False)
    Traceback (most recent call last):
    ...
    depthfix.errors.ParameterError: rotate_z_deg = nan must be a finite number
    """
    turn = check_number("rotate_z_deg", rotate_z_deg, low=-MAX_TURN_DEG, high=MAX_TURN_DEG)
    if not isinstance(mirror_x, bool | np.bool_):
        raise ParameterError("mirror_x", mirror_x, "must be true or false")
    return turn, bool(mirror_x)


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

    Raises
    ------
    ParameterError
        For a turn that is not a finite number of degrees within +-360.
    """
    from OCP.BRepBuilderAPI import BRepBuilderAPI_Transform
    from OCP.gp import gp_Ax1, gp_Ax2, gp_Dir, gp_Pnt, gp_Trsf

    rotate_z_deg, mirror_x = check_variant(rotate_z_deg, mirror_x)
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
        params[key] = plain(rot @ np.asarray(params[key], dtype=float), JSON_DIGITS)
    for key in spec["frames"]:
        params[key] = plain((rot @ np.asarray(params[key], dtype=float).T).T, JSON_DIGITS)
    if mirror_x and "angle_deg" in params:  # a mirrored turn is a turn the other way
        params["angle_deg"] = -float(params["angle_deg"])
    return Feature(label=f.label, kind=f.kind, params=params, shape=shape)
