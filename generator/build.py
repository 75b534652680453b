"""From a definition to a complete bundle folder.

:func:`build_fixture` makes the geometry in memory (validated, fused,
labelled, meshed and measured); :func:`write_bundle` writes every file into a
temporary folder and moves it into place; :func:`build_bundle` does both.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from depthfix import __version__
from depthfix.atomic import atomic_directory, atomic_write_json
from depthfix.bundle import FIXTURE_FILE, REFERENCE_FILE, SCHEMA, sha256_file
from depthfix.errors import DepthfixError
from depthfix.generator.assembly import backplate_solid, fuse_labelled, pattern_plate_solid
from depthfix.generator.definition import Definition, PatternContext, load_definition
from depthfix.generator.features import Feature, transform_feature
from depthfix.generator.layout import BackplateLayout
from depthfix.generator.params import FixtureParams, split_overrides
from depthfix.generator.tessellate import Tessellation, tessellate
from depthfix.generator.validate import check_fixture, shape_bounds_mm
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["BuiltFixture", "build_bundle", "build_fixture", "write_bundle"]

FRAME = ("origin at the centre of the backplate's back face; +x right, +y up, +z out of the front face "
         "toward the camera (as seen from the camera); millimetres")

# Overhangs steeper than this from vertical need support when printed, degrees.
SUPPORT_ANGLE_DEG = 45.0


@dataclass(frozen=True)
class BuiltFixture:
    """A fixture's geometry in memory, ready to be written.

    Attributes
    ----------
    name : str
        Bundle name.
    definition : Definition
    params : FixtureParams
        Shared parameters after overrides.
    pattern_params : dict
        The definition's parameters after overrides.
    features : list of Feature
    labels : dict
        ``{part or feature label: face label}``.
    backplate, pattern : Tessellation
        The lasercut backplate and the printed body (pattern plate + pattern).
    roi_min_mm, roi_max_mm : (3,) float, mm
        Exact box of the test pattern alone (without the plate).
    variant : dict
        Turn and mirror applied to the definition's features.
    """

    name: str
    definition: Definition
    params: FixtureParams
    pattern_params: dict[str, Any]
    features: list[Feature]
    labels: dict[str, int]
    backplate: Tessellation
    pattern: Tessellation
    roi_min_mm: np.ndarray
    roi_max_mm: np.ndarray
    shapes: dict[str, Any] = field(repr=False)
    variant: dict[str, Any] = field(default_factory=dict)

    def reference_mesh(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        """The whole assembly in the fixture frame and its (m,) face labels."""
        b, p = self.backplate, self.pattern
        verts = np.concatenate((b.vertices, p.vertices))
        faces = np.concatenate((b.faces, p.faces + len(b.vertices)))
        return trimesh.Trimesh(verts, faces, process=False), np.concatenate((b.labels, p.labels))

    def print_mesh(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        """The printed body placed flat for printing (lowest point at z = 0) and its (3,) offset, mm."""
        offset = np.array([0.0, 0.0, -float(self.pattern.vertices[:, 2].min())])
        return trimesh.Trimesh(self.pattern.vertices + offset, self.pattern.faces, process=False), offset


def _labels(p: FixtureParams, features: list[Feature]) -> dict[str, int]:
    names = ["backplate", *[f"marker-{i}" for i in p.marker_ids], "pattern-plate"]
    names += [f.label for f in features]
    return {n: i for i, n in enumerate(names)}


def build_fixture(definition: Definition | str | Path, overrides: list[str] | dict[str, Any] | None = None,
                  *, rotate_z_deg: float = 0.0, mirror_x: bool = False, name: str | None = None,
                  tol: Tolerances = DEFAULT_TOLERANCES) -> BuiltFixture:
    """Make a fixture's geometry: validate, fuse, label and mesh it.

    Parameters
    ----------
    definition : Definition, name or path
        A built-in name (``"vertical-cylinders"``) or a definition script.
    overrides : list of "name=value" or dict, optional
        Shared and pattern parameters to change.
    rotate_z_deg : float
        Turn the pattern about z (counter-clockwise seen by the camera), degrees.
    mirror_x : bool
        Mirror the pattern in x.
    name : str, optional
        Bundle name; default: the definition's, with a variant suffix.
    tol : Tolerances

    Raises
    ------
    DepthfixError
        Listing every problem with the parameters or the pattern.
    """
    d = definition if isinstance(definition, Definition) else load_definition(definition)
    params, pattern_params = split_overrides(overrides or [], d.parameters, d.base_params())
    features = list(d.build(PatternContext(fixture=params, params=pattern_params)))
    if not all(isinstance(f, Feature) for f in features):
        raise DepthfixError(f"{d.path.name}: build() must return a list of Feature")
    if rotate_z_deg or mirror_x:
        features = [transform_feature(f, rotate_z_deg=rotate_z_deg, mirror_x=mirror_x) for f in features]
    check_fixture(params, features)
    labels = _labels(params, features)
    back = backplate_solid(params, labels)
    plate = pattern_plate_solid(params)
    body = fuse_labelled(plate, labels["pattern-plate"], [(f, labels[f.label]) for f in features])
    sag = min(params.chordal_deviation_mm, tol.chordal_deviation_mm)
    backplate = tessellate(back, sag, tol.mesher_deflection_mm, tol.mesher_angular_deflection_rad)
    pattern = tessellate(body, sag, tol.mesher_deflection_mm, tol.mesher_angular_deflection_rad)
    _check_printable(pattern, features, labels)
    lows, highs = zip(*(shape_bounds_mm(f.shape) for f in features), strict=True)
    suffix = ""
    if rotate_z_deg:
        suffix += f"-rot{rotate_z_deg:g}"
    if mirror_x:
        suffix += "-mirror"
    return BuiltFixture(
        name=name or d.name + suffix, definition=d, params=params, pattern_params=pattern_params,
        features=features, labels=labels, backplate=backplate, pattern=pattern,
        roi_min_mm=np.min(lows, axis=0), roi_max_mm=np.max(highs, axis=0),
        shapes={"backplate": back.shape, "pattern": body.shape},
        variant={"rotate_z_deg": rotate_z_deg, "mirror_x": mirror_x},
    )


def _check_printable(pattern: Tessellation, features: list[Feature], labels: dict[str, int]) -> None:
    import manifold3d

    mesh = manifold3d.Mesh(vert_properties=np.asarray(pattern.vertices, dtype=np.float32),
                           tri_verts=np.asarray(pattern.faces, dtype=np.uint32))
    solid = manifold3d.Manifold(mesh)
    if solid.status() != manifold3d.Error.NoError:
        raise DepthfixError(f"the printed body is not a valid solid ({solid.status().name})",
                            hint="features must be closed solids")
    parts = solid.decompose()
    if len(parts) > 1:
        # Name the features that ended up in a loose piece.
        tm = trimesh.Trimesh(pattern.vertices, pattern.faces, process=False)
        comp = trimesh.graph.connected_component_labels(tm.face_adjacency, node_count=len(tm.faces))
        plate_comp = np.bincount(comp[pattern.labels == labels["pattern-plate"]]).argmax()
        loose = sorted({lab for lab, i in labels.items()
                        if np.any((pattern.labels == i) & (comp != plate_comp))})
        raise DepthfixError(f"the printed body falls apart into {len(parts)} pieces; loose: {', '.join(loose)}",
                            hint="every feature must touch the pattern plate or a feature that does")


def _files_and_hashes(folder: Path) -> dict[str, str]:
    return {p.name: sha256_file(p) for p in sorted(folder.iterdir()) if p.name != FIXTURE_FILE}


def _overhang_area_mm2(mesh: trimesh.Trimesh) -> float:
    n = mesh.face_normals
    down = n[:, 2] < -np.cos(np.radians(SUPPORT_ANGLE_DEG))
    on_bed = np.all(mesh.vertices[mesh.faces][:, :, 2] < DEFAULT_TOLERANCES.geometry_agreement_mm, axis=1)
    return float(mesh.area_faces[down & ~on_bed].sum())


def fixture_metadata(b: BuiltFixture) -> dict[str, Any]:
    """The ``fixture.json`` contents without ``files`` (see :mod:`depthfix.bundle`)."""
    p = b.params
    layout = BackplateLayout.from_params(p)
    corners = p.marker_corners_mm()
    print_mesh, offset = b.print_mesh()
    return {
        "schema": SCHEMA,
        "name": b.name,
        "description": b.definition.description,
        "units": "mm",
        "frame": FRAME,
        "front_z_mm": p.front_z_mm,
        "dictionary": p.marker_dictionary,
        "markers": [{"id": m.id, "position": m.position, "size_mm": m.size_mm,
                     "center_mm": [m.center_mm[0], m.center_mm[1], p.front_z_mm], "corners": c}
                    for m, c in zip(layout.markers, corners, strict=True)],
        "window": {"min": [-p.window_half_mm[0], -p.window_half_mm[1]],
                   "max": [p.window_half_mm[0], p.window_half_mm[1]]},
        "roi": {"min": [round(float(v), 6) for v in b.roi_min_mm], "max": [round(float(v), 6) for v in b.roi_max_mm]},
        "features": [{"label": f.label, "kind": f.kind, "params": f.json_params(), "face_label": b.labels[f.label]}
                     for f in b.features],
        "parts": [{"name": n, "face_label": i} for n, i in b.labels.items()
                  if n in ("backplate", "pattern-plate") or n.startswith("marker-")],
        "parameters": {**p.to_json(), **{k: (list(v) if isinstance(v, tuple) else v)
                                         for k, v in b.pattern_params.items()}},
        "variant": b.variant,
        "reference_mesh": {"file": REFERENCE_FILE, "faces": int(len(b.backplate.faces) + len(b.pattern.faces)),
                           "max_sag_mm": round(max(b.backplate.max_sag_mm, b.pattern.max_sag_mm), 6),
                           "max_vertex_error_mm": round(max(b.backplate.max_vertex_error_mm,
                                                            b.pattern.max_vertex_error_mm), 9),
                           "mesher_deflection_mm": b.pattern.deflection_mm},
        "print": {"file": "pattern.stl", "translation_mm": offset.tolist(),
                  "height_mm": round(float(print_mesh.extents[2]), 4),
                  "volume_mm3": round(float(print_mesh.volume), 3),
                  "overhang_area_mm2": round(_overhang_area_mm2(print_mesh), 1),
                  "supports_needed": _overhang_area_mm2(print_mesh) > 0.0},
        "generator": {"name": "depthfix", "version": __version__, "definition": b.definition.path.name,
                      "definition_sha256": b.definition.sha256},
    }


def write_bundle(b: BuiltFixture, out_root: str | Path = "out", *, force: bool = False) -> Path:
    """Write every bundle file to ``out_root/<name>/``, all or nothing.

    Returns
    -------
    Path
        The bundle folder.
    """
    from depthfix.generator import export, instructions

    target = Path(out_root) / b.name
    meta = fixture_metadata(b)
    with atomic_directory(target, force=force) as tmp:
        ref, ref_labels = b.reference_mesh()
        export.write_reference_ply(ref, ref_labels, tmp / REFERENCE_FILE)
        pmesh, _ = b.print_mesh()
        export.write_stl(pmesh, tmp / "pattern.stl")
        export.write_3mf(pmesh, tmp / "pattern.3mf", name=f"{b.name} pattern")
        export.write_step([("backplate", b.shapes["backplate"]), ("pattern", b.shapes["pattern"])],
                          tmp / "fixture.step")
        _write_fabrication(b, tmp, ref, ref_labels)
        (tmp / "BUILD.md").write_text(instructions.build_instructions(meta), encoding="utf-8")
        meta["files"] = _files_and_hashes(tmp)
        atomic_write_json(tmp / FIXTURE_FILE, meta)
    return target


def _write_fabrication(b: BuiltFixture, folder: Path, ref: trimesh.Trimesh, labels: np.ndarray) -> None:
    from depthfix.generator import dxf, preview, stickers, svg

    layout = BackplateLayout.from_params(b.params)
    dxf.write_backplate_dxf(layout, folder / "backplate.dxf")
    svg.write_backplate_svg(layout, folder / "backplate.svg")
    stickers.write_sticker_sheets(layout, b.params.marker_dictionary, folder / "stickers.pdf",
                                  folder / "stickers.svg")
    preview.write_preview(b, ref, labels, folder / "preview.png")


def build_bundle(definition: Definition | str | Path, out_root: str | Path = "out",
                 overrides: list[str] | dict[str, Any] | None = None, *, force: bool = False,
                 rotate_z_deg: float = 0.0, mirror_x: bool = False, name: str | None = None) -> Path:
    """Build a definition and write its bundle to ``out_root/<name>/``.

    Parameters
    ----------
    definition : Definition, name or path
    out_root : path
        Parent folder of the bundle.
    overrides : list of "name=value" or dict, optional
    force : bool
        Replace an existing bundle.
    rotate_z_deg, mirror_x, name
        See :func:`build_fixture`.

    Returns
    -------
    Path
        The bundle folder.
    """
    built = build_fixture(definition, overrides, rotate_z_deg=rotate_z_deg, mirror_x=mirror_x, name=name)
    return write_bundle(built, out_root, force=force)
