"""The built-in patterns as ray-castable meshes: the alternatives the pattern check weighs a capture against.

:mod:`depthfix.evaluator.matching` asks whether the claimed bundle explains a
capture clearly better than every other built-in pattern would, seen at the
same registration. Building a built-in bundle needs the CAD kernel and
seconds; the check needs only the surface a camera sees. So each built-in's
features, as ``fixture.json`` describes them (``builtin_patterns.json``, the
built bundles' own ``features``; a test compares it with a fresh build), are
meshed here with :mod:`trimesh`'s primitives, one closed mesh per solid, and
set in the claimed bundle's own backplate, markers and pattern plate (its
faces that are no feature). The meshes are not fused: the first surface a
ray meets on overlapping closed solids is the surface of their union, which is
all a ray cast needs.

One more alternative is *no pattern*: a flat plate flush with the front face
that closes the window (``flat-plate``).

>>> from depthfix.bundle import load_bundle
>>> meshes = alternative_meshes(load_bundle(bundle_path))
>>> sorted(meshes)
['angled-plates', 'flat-plate', 'horizontal-cylinders', 'siemens-star', 'spheres']
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from depthfix.bundle import Bundle
from depthfix.evaluator.references.analytic import Box, Revolved, Sphere, Torus, solid_from_params

__all__ = ["FLAT_PLATE", "alternative_meshes", "builtin_patterns", "feature_mesh"]

FLAT_PLATE = "flat-plate"
"""The alternative without a pattern: a plate flush with the front face over the window."""

_PATTERNS_FILE = Path(__file__).with_name("builtin_patterns.json")
_SECTIONS = 96  # segments of a circle: a sag of r (1 - cos(pi / 96)), 0.01 mm at r = 19 mm
_SPHERE_SUBDIVISIONS = 4  # an icosphere's: a sag under 0.001 r
_FLAT_THICKNESS_MM = 1.0
_SAME_MM = 1e-6


@functools.cache
def builtin_patterns() -> dict[str, tuple[dict[str, Any], ...]]:
    """``{built-in name: its features}``, as each built bundle's ``fixture.json`` lists them."""
    data = json.loads(_PATTERNS_FILE.read_text(encoding="utf-8"))
    return {name: tuple(features) for name, features in data["patterns"].items()}


def _frame(z: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(4, 4): a transform taking +z to the unit vector ``z`` and the origin to ``origin``."""
    m = np.eye(4)
    m[:3, :3] = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], z)[:3, :3]
    m[:3, 3] = origin
    return m


def _revolved(s: Revolved) -> trimesh.Trimesh:
    """A cylinder or cone from its profile ``(rho, t)``: the profile turned about the axis."""
    prof = np.asarray(s.profile_mm, dtype=float)
    mesh = trimesh.creation.revolve(prof, sections=_SECTIONS)
    mesh.apply_transform(_frame(np.asarray(s.axis, float), np.asarray(s.origin_mm, float)))
    return mesh


def _star(p: dict[str, Any]) -> trimesh.Trimesh:
    """A Siemens star: the central disc and the raised sectors (annular wedges from half the disc's radius)."""
    n, h = int(p["sectors"]), float(p["step_height_mm"])
    r_in, r_out = float(p["inner_radius_mm"]), float(p["outer_radius_mm"])
    phase, half = math.radians(float(p["phase_deg"])), math.pi / (2 * n)
    parts = [trimesh.creation.cylinder(r_in, h, sections=_SECTIONS,
                                       transform=_frame(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, h / 2])))]
    for k in range(n):
        c = phase + 2 * math.pi * k / n
        parts.append(_wedge(r_in / 2, r_out, c - half, c + half, h))
    mesh = trimesh.util.concatenate(parts)
    mesh.apply_transform(_frame(np.asarray(p["axis"], float), np.asarray(p["center_mm"], float)))
    return mesh


def _wedge(r0: float, r1: float, a0: float, a1: float, h: float) -> trimesh.Trimesh:
    """The closed annular wedge ``r0 <= r <= r1``, ``a0 <= angle <= a1``, ``0 <= z <= h``."""
    a = np.linspace(a0, a1, max(2, math.ceil(_SECTIONS * (a1 - a0) / (2 * math.pi))) + 1)
    k = len(a)
    ring = np.r_[np.c_[r1 * np.cos(a), r1 * np.sin(a)], np.c_[r0 * np.cos(a), r0 * np.sin(a)]]  # outer, inner
    verts = np.r_[np.c_[ring, np.zeros(2 * k)], np.c_[ring, np.full(2 * k, h)]]
    o, i = np.arange(k), np.arange(k, 2 * k)
    top = 2 * k
    faces = []
    for j in range(k - 1):
        faces += [(o[j], i[j], o[j + 1]), (o[j + 1], i[j], i[j + 1])]  # bottom
        faces += [(o[j] + top, o[j + 1] + top, i[j] + top), (o[j + 1] + top, i[j + 1] + top, i[j] + top)]  # top
        faces += [(o[j], o[j + 1], o[j + 1] + top), (o[j], o[j + 1] + top, o[j] + top)]  # outer side
        faces += [(i[j], i[j] + top, i[j + 1] + top), (i[j], i[j + 1] + top, i[j + 1])]  # inner side
    for e in (0, k - 1):  # the two radial sides
        faces += [(o[e], o[e] + top, i[e] + top), (o[e], i[e] + top, i[e])]
    mesh = trimesh.Trimesh(verts, np.asarray(faces), process=True)
    mesh.fix_normals()
    return mesh


def feature_mesh(kind: str, params: dict[str, Any]) -> trimesh.Trimesh | None:
    """A closed mesh of one feature, from its ``fixture.json`` params, fixture frame, mm.

    Parameters
    ----------
    kind : str
        ``sphere``, ``cylinder``, ``cone``, ``torus``, ``box``, ``plate`` or
        ``siemens-star`` (:mod:`depthfix.generator.features`).
    params : dict
        The feature's params.

    Returns
    -------
    trimesh.Trimesh or None
        None for a kind without a closed form (``mesh``).

    Examples
    --------
    >>> m = feature_mesh("sphere", {"center_mm": [0, 0, 10], "radius_mm": 5.0})
    >>> bool(abs(m.bounds[1][2] - 15.0) < 0.01)
    True
    """
    if kind == "siemens-star":
        return _star(params)
    solid = solid_from_params(kind, "", 0, params)
    if isinstance(solid, Sphere):
        mesh = trimesh.creation.icosphere(_SPHERE_SUBDIVISIONS, solid.radius_mm)
        mesh.apply_translation(solid.center_mm)
        return mesh
    if isinstance(solid, Revolved):
        return _revolved(solid)
    if isinstance(solid, Torus):
        return trimesh.creation.torus(solid.major_radius_mm, solid.minor_radius_mm, major_sections=_SECTIONS,
                                      minor_sections=_SECTIONS // 2,
                                      transform=_frame(solid.axis, solid.center_mm))
    if isinstance(solid, Box):
        m = np.eye(4)
        m[:3, :3] = solid.axes.T
        m[:3, 3] = solid.center_mm
        return trimesh.creation.box(2 * solid.half_mm, transform=m)
    return None


def _parts_mesh(bundle: Bundle) -> trimesh.Trimesh:
    """The bundle's faces that belong to no feature: backplate, markers, pattern plate."""
    keep = np.isin(bundle.face_labels, sorted(set(bundle.parts.values())))
    mesh = bundle.mesh
    parts = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)[keep], process=False)
    parts.remove_unreferenced_vertices()
    return parts


def _flat_plate(bundle: Bundle) -> trimesh.Trimesh:
    (x0, y0), (x1, y1) = bundle.window_mm
    m = np.eye(4)
    m[:3, 3] = [(x0 + x1) / 2, (y0 + y1) / 2, bundle.front_z_mm - _FLAT_THICKNESS_MM / 2]
    return trimesh.creation.box([x1 - x0, y1 - y0, _FLAT_THICKNESS_MM], transform=m)


def _same(a: tuple[dict[str, Any], ...] | list[dict[str, Any]], b: tuple[dict[str, Any], ...]) -> bool:
    """Whether two feature lists describe the same solids (kinds and numbers within 1e-6 mm)."""
    def key(features: Any) -> list[tuple[str, np.ndarray]]:
        out = []
        for f in features:
            nums = [float(x) for k in sorted(f["params"]) for x in np.ravel(f["params"][k])
                    if isinstance(x, int | float) and not isinstance(x, bool)]
            out.append((str(f["kind"]), np.asarray(nums)))
        return sorted(out, key=lambda t: (t[0], tuple(np.round(t[1], 4))))

    ka, kb = key(a), key(b)
    return len(ka) == len(kb) and all(x[0] == y[0] and x[1].shape == y[1].shape
                                      and np.allclose(x[1], y[1], atol=_SAME_MM) for x, y in zip(ka, kb, strict=True))


@functools.lru_cache(maxsize=8)  # per bundle object (compared by identity): their ray-cast scenes are kept
def alternative_meshes(bundle: Bundle) -> dict[str, trimesh.Trimesh]:
    """The patterns a capture registered on ``bundle`` could show instead, each in ``bundle``'s own frame.

    Parameters
    ----------
    bundle : Bundle
        The claimed bundle: its backplate, markers and pattern plate carry
        every alternative.

    Returns
    -------
    dict
        ``{name: mesh}``: each built-in pattern whose features differ from
        ``bundle``'s (a built-in that has a mesh feature is left out), and
        :data:`FLAT_PLATE`.
    """
    parts = _parts_mesh(bundle)
    own = [{"kind": f.kind, "params": f.params} for f in bundle.features]
    out: dict[str, trimesh.Trimesh] = {}
    for name, features in builtin_patterns().items():
        if _same(own, features):
            continue
        meshes = [feature_mesh(f["kind"], f["params"]) for f in features]
        if any(m is None for m in meshes):
            continue
        out[name] = trimesh.util.concatenate([parts, *meshes])
    out[FLAT_PLATE] = trimesh.util.concatenate([parts, _flat_plate(bundle)])
    return out
