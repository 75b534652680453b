"""Patterns given as meshes: an STL, OBJ or 3MF placed in the window.

Each connected component of the file becomes one feature of kind ``mesh``,
labelled ``<file stem>-<n>`` (numbered by lowest x, then y, then z in the
file) or by a list of labels from the TOML ``[mesh]`` table or
``--set labels=a,b``. The file's coordinates are millimetres in the fixture
frame; ``scale``, ``rotate_deg`` (about x, then y, then z, degrees) and
``translate_mm`` move it, and each can be ``--set`` or swept.

The BRep fusion does not apply to a mesh, so the printed body is made by
manifold3d instead: the meshed pattern plate (with any BRep features already
fused in) and every component are unioned with
``Manifold.batch_boolean(..., OpType.Add)``. Every input triangle carries its
face label as manifold's ``face_id``, which the boolean keeps, so each output
triangle knows its feature. The result is an ordinary
:class:`~depthfix.generator.tessellate.Tessellation`, and the same checks and
:func:`~depthfix.generator.build.write_bundle` follow. ``fixture.step`` holds
the backplate as a BRep and this pattern body as a faceted solid (one planar
face per triangle, sharing edges).
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from depthfix.errors import DepthfixError
from depthfix.generator.definitiontype import Definition
from depthfix.generator.features import Feature, mesh_params
from depthfix.generator.params import Range
from depthfix.generator.tessellate import Tessellation
from depthfix.limits import DEFAULT_LIMITS, Limits

__all__ = ["declared_triangles", "faceted_solid", "load_components", "mesh_definition", "mesh_features",
           "union_with_meshes"]

_CACHE: dict[tuple[str, int, int], list[trimesh.Trimesh]] = {}
# Vertices closer than this are one vertex in the STEP's faceted solid, mm (well above
# OCCT's 1e-7 mm confusion and far below the float32 resolution of the mesh files).
_WELD_MM = 1e-5
# A pattern smaller than this across is not printable; with a file in metres it is what one sees, mm.
_TOO_SMALL_MM = 1.0
_METRES_TO_MM = 1000.0
# Bytes of 3MF model XML allowed per triangle before the file is refused unread (a triangle element is
# about 40 bytes and its three vertices about 60 more; 400 leaves room for metadata and whitespace).
_XML_BYTES_PER_TRIANGLE = 400
_CHUNK = 1 << 20
_BINARY_STL_HEADER = 84
_BINARY_STL_TRIANGLE = 50


def _count_in_stream(read: Any, pattern: re.Pattern[bytes], stop: int, overlap: int = 32) -> int:
    """Occurrences of ``pattern`` (shorter than ``overlap`` bytes) in a stream read in chunks; stops past ``stop``."""
    count, tail = 0, b""
    while count <= stop:
        block = read(_CHUNK)
        if not block:
            return count + len(pattern.findall(tail))
        data = tail + block
        cut = max(len(data) - overlap, 0)
        count += sum(1 for m in pattern.finditer(data) if m.start() < cut)
        tail = data[cut:]
    return count


def declared_triangles(path: Path, limit: int) -> int:
    """How many triangles a mesh file holds, counted without loading it (a count past ``limit`` may stop early).

    - binary STL: the header's count (and the file must be as long as it says);
    - ASCII STL: ``endfacet`` keywords, streamed;
    - OBJ: each ``f`` line of k vertices is k - 2 triangles, streamed (and at most
      three vertices per allowed triangle);
    - 3MF: ``<triangle`` elements of the model parts, streamed out of the zip,
      whose declared uncompressed size is checked first.

    Raises
    ------
    DepthfixError
        For a binary STL shorter than its header says, or a 3MF that is not a
        zip or whose model is too large to hold at most ``limit`` triangles.
    """
    suffix = path.suffix.lower()
    size = path.stat().st_size
    with open(path, "rb") as fh:
        if suffix == ".stl":
            head = fh.read(_BINARY_STL_HEADER)
            count = int.from_bytes(head[80:84], "little") if len(head) == _BINARY_STL_HEADER else 0
            if size == _BINARY_STL_HEADER + _BINARY_STL_TRIANGLE * count:
                return count
            if head.lstrip().startswith(b"solid"):
                fh.seek(0)
                return _count_in_stream(fh.read, re.compile(rb"endfacet"), limit)
            if len(head) < _BINARY_STL_HEADER:
                raise DepthfixError(f"{path.name} is not an STL file: {size} bytes, shorter than a binary STL's "
                                    f"header, and no 'solid' line", hint="export the mesh as STL again")
            if size < _BINARY_STL_HEADER + _BINARY_STL_TRIANGLE * count:
                raise DepthfixError(f"{path.name} is a binary STL of {count:,} triangles by its header but has only "
                                    f"{size:,} bytes", hint="the file is truncated; export it again")
            return count
        if suffix == ".obj":
            count = vertices = 0
            for line in fh:
                if line.startswith((b"f ", b"f\t")):
                    count += max(len(line.split()) - 3, 1)
                    if count > limit:
                        break
                elif line.startswith((b"v ", b"v\t")):
                    vertices += 1
                    if vertices > 3 * limit:
                        raise DepthfixError(f"{path.name} has more than {3 * limit:,} vertices, too many for at most "
                                            f"{limit:,} triangles", hint="decimate the mesh")
            return count
    try:
        with zipfile.ZipFile(path) as z:
            models = [i for i in z.infolist() if i.filename.lower().endswith(".model")]
            total = sum(i.file_size for i in models)
            if total > _XML_BYTES_PER_TRIANGLE * limit:
                raise DepthfixError(f"{path.name} holds {total:,} bytes of model XML, too many for at most "
                                    f"{limit:,} triangles", hint="decimate the mesh")
            pattern = re.compile(rb"<(?:\w{1,16}:)?triangle[\s/>]")
            count = 0
            for info in models:
                with z.open(info) as member:
                    count += _count_in_stream(member.read, pattern, limit - count)
            return count
    except (zipfile.BadZipFile, OSError, EOFError, RuntimeError, ValueError) as exc:
        raise DepthfixError(f"cannot read mesh {path.name}: {exc}", hint="a 3MF file is a zip archive") from None


def load_components(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> list[trimesh.Trimesh]:
    """The closed connected components of a mesh file, in label order, in file coordinates (mm).

    Raises
    ------
    DepthfixError
        For an unreadable file, too many triangles or components, or a
        component that is not a closed, consistently wound solid.
    """
    path = Path(path)
    if not path.is_file():
        raise DepthfixError(f"mesh file {path} not found")
    declared = declared_triangles(path, limits.max_mesh_triangles)
    if declared > limits.max_mesh_triangles:
        raise DepthfixError(f"{path.name} has {'more than ' if path.suffix.lower() != '.stl' else ''}"
                            f"{declared:,} triangles; at most {limits.max_mesh_triangles:,}",
                            hint="decimate the mesh; the camera resolves about 0.5 mm at 610 mm")
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key in _CACHE:
        return [c.copy() for c in _CACHE[key]]
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise DepthfixError(f"cannot read mesh {path.name}: {type(exc).__name__}: {exc}",
                            hint="give a binary or ASCII STL, an OBJ or a 3MF, in millimetres") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise DepthfixError(f"{path.name} holds no triangles")
    if len(mesh.faces) > limits.max_mesh_triangles:
        raise DepthfixError(f"{path.name} has {len(mesh.faces)} triangles; at most {limits.max_mesh_triangles}",
                            hint="decimate the mesh; the camera resolves about 0.5 mm at 610 mm")
    if not np.all(np.isfinite(mesh.vertices)):
        raise DepthfixError(f"{path.name} has non-finite vertex coordinates")
    # not mesh.split(): it fills holes (repair=True), and an open surface must be refused, not patched
    comp = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    if int(comp.max()) + 1 > limits.max_pattern_features:
        raise DepthfixError(f"{path.name} has {int(comp.max()) + 1} separate pieces; a pattern may have at most "
                            f"{limits.max_pattern_features}")
    parts = [mesh.submesh([np.flatnonzero(comp == i)], append=True, repair=False) for i in range(int(comp.max()) + 1)]
    if len(parts) > limits.max_pattern_features:
        raise DepthfixError(f"{path.name} has {len(parts)} separate pieces; a pattern may have at most "
                            f"{limits.max_pattern_features}")
    parts = sorted(parts, key=lambda c: tuple(np.round(c.bounds[0], 6)) + tuple(np.round(c.center_mass
                                                                                         if c.is_volume
                                                                                         else c.centroid, 6)))
    problems = []
    for i, c in enumerate(parts):
        if not c.is_watertight or not c.is_winding_consistent:
            problems.append(f"{path.name} piece {i + 1} is not a closed, consistently wound surface "
                            f"({len(c.faces)} triangles near {np.round(c.centroid, 2).tolist()} mm)")
        elif c.volume < 0:
            c.invert()
    if problems:
        raise DepthfixError(f"{path.name} cannot be printed as it is", problems=problems,
                            hint="repair the mesh (close holes, fix normals) in your modeller")
    _CACHE[key] = [c.copy() for c in parts]
    return parts


def _transform(scale: float, rotate_deg: list[float], translate_mm: list[float]) -> np.ndarray:
    from depthfix.generator.primitives import rotation_matrix

    m = np.eye(4)
    m[:3, :3] = rotation_matrix(rotate_deg) * float(scale)
    m[:3, 3] = np.asarray(translate_mm, dtype=float)
    return m


def mesh_features(path: str | Path, *, scale: float = 1.0, rotate_deg: list[float] | None = None,
                  translate_mm: list[float] | None = None, labels: list[str] | None = None,
                  limits: Limits = DEFAULT_LIMITS) -> list[Feature]:
    """One ``mesh`` feature per component of a file, placed in the fixture frame.

    Parameters
    ----------
    path : path
        STL, OBJ or 3MF, mm.
    scale : float
        Uniform scale about the file's origin.
    rotate_deg : (3,) float, degrees
        About fixture x, then y, then z, after scaling.
    translate_mm : (3,) float, mm
        Moves it last.
    labels : list of str, optional
        One per component; default ``<stem>-1``, ``<stem>-2``...
    limits : Limits

    Raises
    ------
    DepthfixError
        Also for a mesh under 1 mm across once scaled: not printable, and
        what a file in metres looks like (the hint says ``scale=1000``).
    """
    path = Path(path)
    parts = load_components(path, limits)
    lo = np.min([p.bounds[0] for p in parts], axis=0) * float(scale)
    hi = np.max([p.bounds[1] for p in parts], axis=0) * float(scale)
    across = float(np.max(hi - lo))
    if across < _TOO_SMALL_MM:
        metres = across * _METRES_TO_MM
        raise DepthfixError(f"{path.name} is {across:.4g} mm across at scale {scale:g}: far too small to print "
                            f"(at scale {scale * _METRES_TO_MM:g} it would be {metres:.4g} mm)",
                            hint=f"a mesh in metres: set scale = {scale * _METRES_TO_MM:g} "
                                 f"(--set scale={scale * _METRES_TO_MM:g}, or scale in the TOML [mesh] table)")
    labels = list(labels) if labels else default_labels(path, len(parts))
    if len(labels) != len(parts):
        raise DepthfixError(f"{path.name} has {len(parts)} pieces but {len(labels)} labels were given",
                            hint="give one label per piece, in order of lowest x")
    m = _transform(scale, rotate_deg or [0.0, 0.0, 0.0], translate_mm or [0.0, 0.0, 0.0])
    out = []
    for i, (part, label) in enumerate(zip(parts, labels, strict=True)):
        part.apply_transform(m)
        out.append(Feature(label=label, kind="mesh", params=mesh_params(part, path.name, i), shape=part))
    return out


def default_labels(path: Path, n: int) -> list[str]:
    """``<stem>-1`` ... ``<stem>-n``."""
    stem = "".join(c if c.isalnum() or c in "_.+-" else "-" for c in path.stem) or "mesh"
    return [f"{stem}-{i + 1}" for i in range(n)]


def mesh_definition(path: str | Path, settings: dict[str, Any] | None = None, *, description: str | None = None,
                    spec_path: Path | None = None, extra_build: Any = None,
                    extra_parameters: dict[str, Any] | None = None, fixture_defaults: dict[str, Any] | None = None,
                    limits: Limits = DEFAULT_LIMITS) -> Any:
    """A :class:`~depthfix.generator.definition.Definition` for a mesh file.

    Parameters
    ----------
    path : path
        The mesh.
    settings : dict, optional
        ``scale``, ``rotate_deg``, ``translate_mm``, ``labels`` defaults (the
        TOML ``[mesh]`` table); each becomes a ``--set`` parameter.
    description : str, optional
    spec_path : Path, optional
        The TOML spec that names the mesh (it then names the definition).
    extra_build : callable, optional
        ``f(params) -> list[Feature]``: primitives of the same spec.
    extra_parameters, fixture_defaults : dict, optional
        The spec's ``[parameters]`` and ``[fixture]``.
    limits : Limits
        Bounds the file, checked from its header before it is loaded.
    """
    path = Path(path)
    parts = load_components(path, limits)
    s = dict(settings or {})
    parameters = {"scale": float(s.get("scale", 1.0)),
                  "rotate_deg": [float(x) for x in s.get("rotate_deg", [0.0, 0.0, 0.0])],
                  "translate_mm": [float(x) for x in s.get("translate_mm", [0.0, 0.0, 0.0])],
                  "labels": list(s.get("labels") or default_labels(path, len(parts)))}
    parameters.update(extra_parameters or {})

    def build(ctx: Any) -> list[Feature]:
        p = ctx.params
        if len(p["rotate_deg"]) != 3 or len(p["translate_mm"]) != 3:
            raise DepthfixError("rotate_deg and translate_mm need 3 values each")
        feats = mesh_features(path, scale=p["scale"], rotate_deg=list(p["rotate_deg"]),
                              translate_mm=list(p["translate_mm"]), labels=list(p["labels"]), limits=limits)
        return (extra_build(p) if extra_build else []) + feats

    main = spec_path or path
    return Definition(name=main.stem.replace("_", "-"), description=description or f"mesh pattern {path.name}",
                      path=main, parameters=parameters, fixture_defaults=dict(fixture_defaults or {}), build=build,
                      sources=(path,) if spec_path else (), format="mesh", bounds=dict(MESH_BOUNDS))


MESH_BOUNDS = {"scale": Range(0.0, 1.0e4, low_open=True)}
"""The range of a mesh pattern's ``scale`` (``rotate_deg`` and ``translate_mm`` follow their unit suffixes)."""


def _manifold(vertices: np.ndarray, faces: np.ndarray, face_labels: np.ndarray) -> Any:
    import manifold3d

    mesh = manifold3d.Mesh64(vert_properties=np.array(vertices, dtype=np.float64, order="C"),
                             tri_verts=np.array(faces, dtype=np.uint64, order="C"),
                             face_id=np.array(face_labels, dtype=np.uint64, order="C"))
    return manifold3d.Manifold(mesh)


def union_with_meshes(body: Tessellation, features: list[tuple[Feature, int]]) -> Tessellation:
    """Union a meshed, labelled body with mesh features, keeping every triangle's label.

    Parameters
    ----------
    body : Tessellation
        The pattern plate (and any fused BRep features), mm.
    features : list of (Feature, int)
        Mesh features and their face labels.

    Returns
    -------
    Tessellation
        The printed body; its accuracy figures are the BRep part's (a mesh
        feature is its own exact reference).

    Raises
    ------
    DepthfixError
        Naming any feature manifold3d does not accept as a solid.
    """
    import manifold3d

    solids = [_manifold(body.vertices, body.faces, body.labels)]
    problems = []
    for f, label in features:
        m = _manifold(f.shape.vertices, f.shape.faces, np.full(len(f.shape.faces), label))
        if m.status() != manifold3d.Error.NoError:
            problems.append(f"feature {f.label}: manifold3d does not accept it as a solid ({m.status().name})")
        solids.append(m)
    if solids[0].status() != manifold3d.Error.NoError:
        problems.insert(0, f"the pattern plate mesh is not a valid solid ({solids[0].status().name})")
    if problems:
        raise DepthfixError("the mesh pattern cannot be joined to the pattern plate", problems=problems,
                            hint="each piece must be a closed, manifold, consistently wound surface")
    out = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add).to_mesh64()
    # copies: manifold3d's arrays are read-only views, which its own constructors refuse
    verts = np.array(np.asarray(out.vert_properties)[:, :3], dtype=np.float64)
    faces = np.array(out.tri_verts, dtype=np.int64)
    labels = np.array(out.face_id, dtype=np.int64)
    verts, faces, keep = _weld(verts, faces, _WELD_MM)
    labels = labels[keep]
    return Tessellation(vertices=verts, faces=faces, labels=labels, max_sag_mm=body.max_sag_mm,
                        max_vertex_error_mm=body.max_vertex_error_mm, deflection_mm=body.deflection_mm)


def _weld(vertices: np.ndarray, faces: np.ndarray, tol_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol_mm`` and drop the triangles that collapse.

    A mesh feature stored in float32 that is meant to touch the plate misses
    it by about 1e-6 mm, and the union then leaves sliver triangles whose
    corners coincide once written to STL again; welding them keeps the body
    watertight through a float32 round trip.

    Returns
    -------
    vertices : (n', 3) float, mm
    faces : (m', 3) int
    keep : (m,) bool
        Which input triangles survive.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(vertices)
    pairs = np.array(sorted(cKDTree(vertices).query_pairs(tol_mm)), dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return vertices, faces, np.ones(len(faces), dtype=bool)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, cluster = connected_components(graph, directed=False)
    first = np.full(cluster.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, cluster, np.arange(n))
    f = cluster[faces]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return vertices[first], f[keep], keep


def faceted_solid(t: Tessellation) -> Any:
    """A closed mesh as an OCP solid of planar triangles with shared edges (for STEP).

    Parameters
    ----------
    t : Tessellation
        Watertight, consistently wound, mm.
    """
    from OCP.BRep import BRep_Builder, BRep_Tool
    from OCP.BRepBuilderAPI import (
        BRepBuilderAPI_MakeEdge,
        BRepBuilderAPI_MakeFace,
        BRepBuilderAPI_MakeVertex,
        BRepBuilderAPI_MakeWire,
    )
    from OCP.GeomAdaptor import GeomAdaptor_Surface
    from OCP.gp import gp_Pnt
    from OCP.TopAbs import TopAbs_REVERSED
    from OCP.TopoDS import TopoDS_Shell, TopoDS_Solid

    mesh = trimesh.Trimesh(t.vertices, t.faces, process=False)
    # OCCT joins points closer than Precision::Confusion (1e-7 mm); a boolean's sliver
    # triangles can put distinct vertices there, so vertices are identified by position.
    key = np.round(np.asarray(mesh.vertices) / _WELD_MM).astype(np.int64)
    _, ident = np.unique(key, axis=0, return_inverse=True)
    ident = ident.reshape(-1)
    verts: dict[int, Any] = {}
    edges: dict[tuple[int, int], Any] = {}

    def vertex(i: int) -> Any:
        v = verts.get(int(ident[i]))
        if v is None:
            v = verts[int(ident[i])] = BRepBuilderAPI_MakeVertex(gp_Pnt(*mesh.vertices[i].tolist())).Vertex()
        return v

    def edge(a: int, b: int) -> Any:
        k = (int(ident[a]), int(ident[b])) if ident[a] < ident[b] else (int(ident[b]), int(ident[a]))
        e = edges.get(k)
        if e is None:
            e = edges[k] = BRepBuilderAPI_MakeEdge(vertex(a), vertex(b)).Edge()
        return e

    builder = BRep_Builder()
    shell = TopoDS_Shell()
    builder.MakeShell(shell)
    areas = np.asarray(mesh.area_faces)
    for (a, b, c), n, area in zip(mesh.faces.tolist(), mesh.face_normals, areas, strict=True):
        if len({int(ident[a]), int(ident[b]), int(ident[c])}) < 3 or area < _WELD_MM ** 2:
            continue  # a sliver with no area of its own
        maker = BRepBuilderAPI_MakeFace(BRepBuilderAPI_MakeWire(edge(a, b), edge(b, c), edge(c, a)).Wire(), True)
        if not maker.IsDone():
            continue
        face = maker.Face()
        d = GeomAdaptor_Surface(BRep_Tool.Surface_s(face)).Plane().Axis().Direction()
        sign = -1.0 if face.Orientation() == TopAbs_REVERSED else 1.0
        if sign * (d.X() * n[0] + d.Y() * n[1] + d.Z() * n[2]) < 0:
            face.Reverse()
        builder.Add(shell, face)
    shell.Closed(True)
    solid = TopoDS_Solid()
    builder.MakeSolid(solid)
    builder.Add(solid, shell)
    return solid
