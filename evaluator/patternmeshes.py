"""The built-in patterns as ray-castable references: the alternatives the pattern check weighs a capture against.

:mod:`depthfix.evaluator.matching` asks whether the claimed bundle explains a
capture clearly better than every other built-in pattern would, seen at the
same registration. Building a built-in bundle needs the CAD kernel and
seconds; the check needs only the surface a camera sees. So each built-in's
features, as ``fixture.json`` describes them (``builtin_patterns.json``, the
built bundles' own ``features``; a test compares it with a fresh build), are
tessellated here (NumPy: surfaces of revolution, boxes, the star's wedges; no
trimesh, which an evaluation does not import), one closed mesh per solid, its
circles within ``_MAX_SAG_MM``; spheres are kept as spheres and cast in closed
form. They are set in the claimed bundle's own backplate, markers and pattern
plate (its faces that are no feature), as layers cast apart. Nothing is fused:
the first surface a ray meets on overlapping closed solids is the surface of
their union, which is all a ray cast needs.

One more alternative is *no pattern*: a flat plate flush with the front face
that closes the window (``flat-plate``).

>>> from depthfix.bundle import load_bundle
>>> layers = alternative_layers(load_bundle(bundle_path))
>>> sorted(layers)
['angled-plates', 'flat-plate', 'horizontal-cylinders', 'siemens-star', 'spheres']
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.evaluator.references.analytic import Box, Revolved, Sphere, Torus, solid_from_params
from depthfix.jsonio import read_object
from depthfix.meshrecord import MeshRecord
from depthfix.raycast import Spheres

__all__ = ["FLAT_PLATE", "alternative_layers", "builtin_patterns", "feature_mesh"]

FLAT_PLATE = "flat-plate"
"""The alternative without a pattern: a plate flush with the front face over the window."""

_PATTERNS_FILE = Path(__file__).with_name("builtin_patterns.json")
_MAX_SAG_MM = 0.01
"""How far a chord of a tessellated circle may fall inside it: under a tenth of the likelihood's noise floor
(:attr:`~depthfix.evaluator.options.MatchLimits.noise_floor_mm`, 0.25 mm), so the check cannot tell the polygon
from the circle."""
_MIN_SECTIONS = 12
_FLAT_THICKNESS_MM = 1.0
_SAME_MM = 1e-6
_Mesh = tuple[np.ndarray, np.ndarray]  # (v, 3) float vertices, mm, and (f, 3) int faces


@functools.cache
def builtin_patterns() -> dict[str, tuple[dict[str, Any], ...]]:
    """``{built-in name: its features}``, as each built bundle's ``fixture.json`` lists them."""
    data = read_object(_PATTERNS_FILE, "the built-in patterns file", required=("patterns",))
    return {name: tuple(features) for name, features in data["patterns"].items()}


def _rotation(z: np.ndarray) -> np.ndarray:
    """(3, 3): a rotation taking +z to the unit vector ``z`` (Rodrigues)."""
    z = np.asarray(z, dtype=float) / np.linalg.norm(z)
    c = float(z[2])
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    k = np.array([[0.0, 0.0, z[0]], [0.0, 0.0, z[1]], [-z[0], -z[1], 0.0]])  # [axis x] for axis = z0 x z
    return np.eye(3) + k + k @ k / (1 + c)


def _placed(mesh: _Mesh, axis: np.ndarray, origin: np.ndarray) -> _Mesh:
    """The mesh built about +z through the origin, turned to ``axis`` and moved to ``origin``."""
    verts, faces = mesh
    return verts @ _rotation(axis).T + np.asarray(origin, dtype=float), faces


def _sections(radius_mm: float) -> int:
    """The segments of a circle of this radius whose chords fall at most ``_MAX_SAG_MM`` inside it (even, >= 12).

    >>> _sections(19.0), _sections(3.0), _sections(1.0)
    (98, 40, 24)
    """
    r = abs(float(radius_mm))
    if r <= _MAX_SAG_MM:
        return _MIN_SECTIONS
    n = math.ceil(math.pi / math.acos(1.0 - _MAX_SAG_MM / r))
    return max(_MIN_SECTIONS, n + n % 2)


def _revolve(profile: np.ndarray, closed: bool = False) -> _Mesh:
    """The surface of revolution of a ``(rho, t)`` profile (k, 2) about +z.

    An open profile runs from the axis to the axis (a solid of revolution);
    a closed one is a ring (a torus's circle). The circles have the
    :func:`_sections` of the profile's largest radius.
    """
    prof = np.asarray(profile, dtype=float)
    k = len(prof)
    sections = _sections(float(np.abs(prof[:, 0]).max()))
    a = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    verts = np.stack((prof[:, 0, None] * np.cos(a), prof[:, 0, None] * np.sin(a),
                      np.broadcast_to(prof[:, 1, None], (k, sections))), axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(k if closed else k - 1), np.arange(sections), indexing="ij")
    i2, j2 = (i + 1) % k, (j + 1) % sections
    p00, p01, p10, p11 = i * sections + j, i * sections + j2, i2 * sections + j, i2 * sections + j2
    faces = np.concatenate((np.stack((p00, p10, p11), -1).reshape(-1, 3), np.stack((p00, p11, p01), -1).reshape(-1, 3)))
    return verts, faces


def _box(center: np.ndarray, axes: np.ndarray, half: np.ndarray) -> _Mesh:
    """A box: ``axes`` rows are its own x, y, z; ``half`` its half sizes."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    verts = (corners * half) @ np.asarray(axes, dtype=float) + center
    quads = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))
    faces = np.array([f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))])
    return verts, faces


def _star(p: dict[str, Any]) -> _Mesh:
    """A Siemens star: the central disc and the raised sectors (annular wedges from half the disc's radius)."""
    n, h = int(p["sectors"]), float(p["step_height_mm"])
    r_in, r_out = float(p["inner_radius_mm"]), float(p["outer_radius_mm"])
    phase, half = math.radians(float(p["phase_deg"])), math.pi / (2 * n)
    parts = [_revolve(np.array([[0.0, 0.0], [r_in, 0.0], [r_in, h], [0.0, h]]))]
    for k in range(n):
        c = phase + 2 * math.pi * k / n
        parts.append(_wedge(r_in / 2, r_out, c - half, c + half, h))
    return _placed(_join(parts), np.asarray(p["axis"], float), np.asarray(p["center_mm"], float))


def _wedge(r0: float, r1: float, a0: float, a1: float, h: float) -> _Mesh:
    """The closed annular wedge ``r0 <= r <= r1``, ``a0 <= angle <= a1``, ``0 <= z <= h``."""
    a = np.linspace(a0, a1, max(2, math.ceil(_sections(r1) * (a1 - a0) / (2 * math.pi))) + 1)
    k = len(a)
    ring = np.r_[np.c_[r1 * np.cos(a), r1 * np.sin(a)], np.c_[r0 * np.cos(a), r0 * np.sin(a)]]  # outer, inner
    verts = np.r_[np.c_[ring, np.zeros(2 * k)], np.c_[ring, np.full(2 * k, h)]]
    o, i, top = np.arange(k), np.arange(k, 2 * k), 2 * k
    faces = []
    for j in range(k - 1):
        for lift in (0, top):  # bottom and top
            faces += [(o[j] + lift, i[j] + lift, o[j + 1] + lift), (o[j + 1] + lift, i[j] + lift, i[j + 1] + lift)]
        for ring_ in (o, i):  # the outer and the inner side
            faces += [(ring_[j], ring_[j + 1], ring_[j + 1] + top), (ring_[j], ring_[j + 1] + top, ring_[j] + top)]
    for e in (0, k - 1):  # the two radial sides
        faces += [(o[e], o[e] + top, i[e] + top), (o[e], i[e] + top, i[e])]
    return verts, np.asarray(faces)


def _join(parts: list[_Mesh]) -> _Mesh:
    """One vertex and face array of several meshes."""
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return (np.concatenate([v for v, _ in parts]),
            np.concatenate([f + o for (_, f), o in zip(parts, offsets, strict=True)]))


def feature_mesh(kind: str, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """A closed triangle mesh of one feature, from its ``fixture.json`` params, fixture frame, mm.

    Parameters
    ----------
    kind : str
        ``sphere``, ``cylinder``, ``cone``, ``torus``, ``box``, ``plate`` or
        ``siemens-star`` (:mod:`depthfix.generator.features`).
    params : dict
        The feature's params.

    Returns
    -------
    ((v, 3) float, (f, 3) int) or None
        Vertices (mm) and faces; None for a kind without a closed form (``mesh``).

    Examples
    --------
    >>> verts, faces = feature_mesh("sphere", {"center_mm": [0, 0, 10], "radius_mm": 5.0})
    >>> round(float(verts[:, 2].max()), 6), round(float(verts[:, 2].min()), 6)
    (15.0, 5.0)
    """
    if kind == "siemens-star":
        return _star(params)
    solid = solid_from_params(kind, "", 0, params)
    if isinstance(solid, Sphere):
        t = np.linspace(0.0, math.pi, _sections(solid.radius_mm) // 2 + 1)
        arc = np.c_[solid.radius_mm * np.sin(t), -solid.radius_mm * np.cos(t)]  # south pole to north pole
        return _placed(_revolve(arc), np.array([0.0, 0.0, 1.0]), solid.center_mm)
    if isinstance(solid, Revolved):
        return _placed(_revolve(solid.profile_mm), solid.axis, solid.origin_mm)
    if isinstance(solid, Torus):
        t = np.linspace(0.0, 2 * math.pi, _sections(solid.minor_radius_mm), endpoint=False)
        circle = np.c_[solid.major_radius_mm + solid.minor_radius_mm * np.cos(t), solid.minor_radius_mm * np.sin(t)]
        return _placed(_revolve(circle, closed=True), solid.axis, solid.center_mm)
    if isinstance(solid, Box):
        return _box(solid.center_mm, solid.axes, solid.half_mm)
    return None


def _parts_mesh(bundle: Bundle) -> _Mesh:
    """The bundle's faces that belong to no feature: backplate, markers, pattern plate."""
    keep = np.isin(bundle.face_labels, sorted(set(bundle.parts.values())))
    return np.asarray(bundle.mesh.vertices, dtype=float), np.asarray(bundle.mesh.faces)[keep]


def _flat_plate(bundle: Bundle) -> _Mesh:
    (x0, y0), (x1, y1) = bundle.window_mm
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, bundle.front_z_mm - _FLAT_THICKNESS_MM / 2])
    return _box(centre, np.eye(3), np.array([(x1 - x0) / 2, (y1 - y0) / 2, _FLAT_THICKNESS_MM / 2]))


def _record(parts: list[_Mesh]) -> MeshRecord:
    verts, faces = _join(parts)
    return MeshRecord(verts, faces.astype(np.int64), np.zeros(len(faces), dtype=np.int64))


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
def alternative_layers(bundle: Bundle) -> dict[str, tuple[MeshRecord | Spheres, ...]]:
    """The patterns a capture registered on ``bundle`` could show instead, each in ``bundle``'s own frame.

    Each is a reference in layers, whose union it is: a ray's first hit is
    the nearest of its hits on the layers
    (:func:`~depthfix.evaluator.smoothing.reference_depths`). The first layer
    is the claimed bundle's backplate, markers and pattern plate, the same
    object in every alternative, so it is cast once for them all; then the
    pattern's tessellated features, and its spheres, cast in closed form
    (:class:`~depthfix.raycast.Spheres`: exact, and no 10⁴ triangles to
    build a tree over).

    Parameters
    ----------
    bundle : Bundle
        The claimed bundle: its backplate, markers and pattern plate carry
        every alternative.

    Returns
    -------
    dict
        ``{name: (parts, pattern[, spheres])}``: each built-in pattern whose
        features differ from ``bundle``'s (a built-in that has a mesh feature
        is left out), and :data:`FLAT_PLATE`.

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> layers = alternative_layers(load_bundle(bundle_path))
    >>> len({id(ref[0]) for ref in layers.values()}), len(layers["flat-plate"][1].faces)  # one parts layer; a box
    (1, 12)
    >>> [type(layer).__name__ for layer in layers["spheres"]]  # parts, the two rods, six spheres
    ['MeshRecord', 'MeshRecord', 'Spheres']
    """
    parts = _record([_parts_mesh(bundle)])
    own = [{"kind": f.kind, "params": f.params} for f in bundle.features]
    out: dict[str, tuple[MeshRecord | Spheres, ...]] = {}
    for name, features in builtin_patterns().items():
        if _same(own, features):
            continue
        spheres = [solid_from_params(f["kind"], "", 0, f["params"]) for f in features if f["kind"] == "sphere"]
        meshes = [feature_mesh(f["kind"], f["params"]) for f in features if f["kind"] != "sphere"]
        if any(m is None for m in meshes):
            continue
        layers: list[MeshRecord | Spheres] = [parts]
        if meshes:
            layers.append(_record(meshes))  # type: ignore[arg-type]
        if spheres:
            layers.append(Spheres(np.array([sp.center_mm for sp in spheres], dtype=float),
                                  np.array([sp.radius_mm for sp in spheres], dtype=float)))
        out[name] = tuple(layers)
    out[FLAT_PLATE] = (parts, _record([_flat_plate(bundle)]))
    return out
