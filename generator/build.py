"""From a definition to a complete bundle folder.

:func:`build_fixture` makes the geometry in memory (validated, fused,
labelled, meshed and measured); :func:`write_bundle` writes every file into a
temporary folder and moves it into place; :func:`build_bundle` does both.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from depthfix import __version__
from depthfix.atomic import atomic_directory, atomic_write_json
from depthfix.bundle import FIXTURE_FILE, INTEGRITY_KEY, REFERENCE_FILE, SCHEMA, content_sha256
from depthfix.errors import DepthfixError
from depthfix.generator.assembly import (
    LabelledShape,
    backplate_solid,
    face_map,
    fuse_labelled,
    pattern_plate_solid,
)
from depthfix.generator.checks import (
    hidden_problems,
    loose_problems,
    overhang_faces,
    overhang_problems,
    thickness_problems,
)
from depthfix.generator.definition import Definition, PatternContext, load_definition
from depthfix.generator.features import Feature, check_variant, is_mesh_feature, transform_feature
from depthfix.generator.layout import BackplateLayout
from depthfix.generator.params import FixtureParams, split_overrides
from depthfix.generator.tessellate import Tessellation, tessellate
from depthfix.generator.validate import check_params, feature_report, shape_bounds_mm
from depthfix.hashing import sha256_file
from depthfix.jsonio import dumps
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["BuiltFixture", "build_bundle", "build_fixture", "check_summary", "write_bundle"]

FRAME = ("origin at the centre of the backplate's back face; +x right, +y up, +z out of the front face "
         "toward the camera (as seen from the camera); millimetres")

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
        Turn and mirror applied to the definition's features (and a sweep's value).
    shapes : dict
        ``backplate`` and ``pattern`` solids for STEP; ``pattern`` is None for a
        pattern joined as a mesh (see :meth:`step_parts`).
    tol : Tolerances
        The tolerances it was built and checked with; the metadata uses the same.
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
    tol: Tolerances = DEFAULT_TOLERANCES

    def reference_mesh(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        """The whole assembly in the fixture frame and its (m,) face labels."""
        b, p = self.backplate, self.pattern
        verts = np.concatenate((b.vertices, p.vertices))
        faces = np.concatenate((b.faces, p.faces + len(b.vertices)))
        return trimesh.Trimesh(verts, faces, process=False), np.concatenate((b.labels, p.labels))

    @property
    def pattern_is_mesh(self) -> bool:
        """The printed body was joined by manifold3d from meshes (a mesh pattern)."""
        return self.shapes.get("pattern") is None

    def step_parts(self) -> list[tuple[str, Any]]:
        """``[(name, TopoDS_Shape)]`` for ``fixture.step``.

        A mesh pattern's body has no BRep; it is written as a faceted solid
        (one planar face per triangle of the printed body).
        """
        pattern = self.shapes.get("pattern")
        if pattern is None:
            from depthfix.generator.meshpattern import faceted_solid

            pattern = faceted_solid(self.pattern)
        return [("backplate", self.shapes["backplate"]), ("pattern", pattern)]

    def print_mesh(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        """The printed body placed flat for printing (lowest point at z = 0) and its (3,) offset, mm."""
        offset = np.array([0.0, 0.0, -float(self.pattern.vertices[:, 2].min())])
        return trimesh.Trimesh(self.pattern.vertices + offset, self.pattern.faces, process=False), offset


def _labels(p: FixtureParams, features: list[Feature]) -> dict[str, int]:
    names = ["backplate", *[f"marker-{i}" for i in p.marker_ids], "pattern-plate"]
    names += [f.label for f in features]
    return {n: i for i, n in enumerate(names)}


def _cannot(problems: list[str]) -> DepthfixError:
    return DepthfixError(f"the fixture cannot be built ({len(problems)} problem{'s' if len(problems) > 1 else ''})",
                         problems=problems, hint="fix the parameters named above (--set name=value) or the definition")


def build_fixture(definition: Definition | str | Path, overrides: list[str] | dict[str, Any] | None = None,
                  *, rotate_z_deg: float = 0.0, mirror_x: bool = False, name: str | None = None,
                  variant: dict[str, Any] | None = None, tol: Tolerances = DEFAULT_TOLERANCES,
                  limits: Limits = DEFAULT_LIMITS) -> BuiltFixture:
    """Make a fixture's geometry: validate, fuse, label, mesh and check it.

    Parameters
    ----------
    definition : Definition, name or path
        A built-in name (``"vertical-cylinders"``), a script, a TOML spec or a mesh.
    overrides : list of "name=value" or dict, optional
        Shared and pattern parameters to change.
    rotate_z_deg : float
        Turn the pattern about z (counter-clockwise seen by the camera), degrees.
    mirror_x : bool
        Mirror the pattern in x.
    name : str, optional
        Bundle name; default: the definition's, with a variant suffix.
    variant : dict, optional
        More to record under ``variant`` in ``fixture.json`` (a sweep's parameter and value).
    tol : Tolerances
        Thresholds of the checks and the mesh; kept on the result.
    limits : Limits
        Sizes of the inputs (spec and mesh files, feature count, thickness samples).

    Raises
    ------
    ParameterError
        For a turn that is not finite within +-360 degrees, or a parameter
        value out of its range (named by its library name, ``rotate_z_deg``,
        ``kerf_mm``...).
    DepthfixError
        Listing every problem with the parameters, the features, and the
        meshed body (loose pieces, unsupported overhangs, hidden features,
        thin mesh walls) at once.
    """
    rotate_z_deg, mirror_x = check_variant(rotate_z_deg, mirror_x)
    d = definition if isinstance(definition, Definition) else load_definition(definition, limits)
    params, pattern_params = split_overrides(overrides or [], d.parameters, d.base_params(), d.bounds)
    problems = check_params(params, tol)
    if problems:
        raise _cannot(problems)
    features = d.make_features(PatternContext(fixture=params, params=pattern_params))
    if rotate_z_deg or mirror_x:
        features = [transform_feature(f, rotate_z_deg=rotate_z_deg, mirror_x=mirror_x) for f in features]
    problems, flagged, buildable = feature_report(features, params, tol, limits)
    if not buildable:
        raise _cannot(problems)
    problems += thickness_problems(features, params, limits)
    try:
        labels, back, body, backplate, pattern = _geometry(params, features, tol)
    except DepthfixError as exc:
        raise _cannot([*problems, exc.message, *exc.problems]) from None
    problems += loose_problems(pattern, labels, flagged)
    problems += overhang_problems(pattern, labels, params, tol, flagged)
    problems += hidden_problems(pattern, labels, features, params, tol, flagged)
    if problems:
        raise _cannot(problems)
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
        shapes={"backplate": back.shape, "pattern": body},
        variant={"rotate_z_deg": rotate_z_deg, "mirror_x": mirror_x, **(variant or {})}, tol=tol,
    )


def _geometry(params: FixtureParams, features: list[Feature], tol: Tolerances
              ) -> tuple[dict[str, int], LabelledShape, Any, Tessellation, Tessellation]:
    """Labels, backplate solid, pattern solid (None for a mesh pattern) and both meshes."""
    labels = _labels(params, features)
    back = backplate_solid(params, labels)
    plate = pattern_plate_solid(params)
    breps = [(f, labels[f.label]) for f in features if not is_mesh_feature(f)]
    meshes = [(f, labels[f.label]) for f in features if is_mesh_feature(f)]
    if breps:
        body = fuse_labelled(plate, labels["pattern-plate"], breps)
    else:
        body = LabelledShape(shape=plate, face_labels=(labels["pattern-plate"],) * face_map(plate).Extent())
    sag = min(params.chordal_deviation_mm, tol.chordal_deviation_mm)
    backplate = tessellate(back, sag, tol.mesher_deflection_mm, tol.mesher_angular_deflection_rad)
    pattern = tessellate(body, sag, tol.mesher_deflection_mm, tol.mesher_angular_deflection_rad)
    if meshes:
        from depthfix.generator.meshpattern import union_with_meshes

        pattern = union_with_meshes(pattern, meshes)
    return labels, back, (None if meshes else body.shape), backplate, pattern


def check_summary(b: BuiltFixture) -> dict[str, Any]:
    """What ``depthfix check`` reports for a fixture that passed every check.

    Returns
    -------
    dict
        ``features`` (count), ``labels``, ``roi_min_mm`` / ``roi_max_mm`` (3 each, mm),
        ``print_height_mm``, ``overhang_area_mm2`` (beyond ``max_overhang_deg``),
        ``supports``, ``reference_faces``.
    """
    pm, _ = b.print_mesh()
    return {"name": b.name, "features": len(b.features), "labels": [f.label for f in b.features],
            "roi_min_mm": [round(float(v), 3) for v in b.roi_min_mm],
            "roi_max_mm": [round(float(v), 3) for v in b.roi_max_mm],
            "print_height_mm": round(float(pm.extents[2]), 3),
            "overhang_area_mm2": round(_overhang_area_mm2(pm, b.params.max_overhang_deg, b.tol), 1),
            "max_overhang_deg": b.params.max_overhang_deg, "supports": b.params.supports,
            "reference_faces": int(len(b.backplate.faces) + len(b.pattern.faces))}


def _files_and_hashes(folder: Path) -> dict[str, str]:
    return {p.name: sha256_file(p) for p in sorted(folder.iterdir()) if p.name != FIXTURE_FILE}


def _overhang_area_mm2(mesh: trimesh.Trimesh, max_overhang_deg: float, tol: Tolerances) -> float:
    mask = overhang_faces(mesh, max_overhang_deg, tol.geometry_agreement_mm)
    return float(mesh.area_faces[mask].sum())


def fixture_metadata(b: BuiltFixture) -> dict[str, Any]:
    """The ``fixture.json`` contents without ``files`` (see :mod:`depthfix.bundle`)."""
    p = b.params
    layout = BackplateLayout.from_params(p)
    corners = p.marker_corners_mm()
    print_mesh, offset = b.print_mesh()
    overhang = _overhang_area_mm2(print_mesh, p.max_overhang_deg, b.tol)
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
                  "overhang_area_mm2": round(overhang, 1), "max_overhang_deg": p.max_overhang_deg,
                  "supports_needed": overhang > 0.0},
        "generator": {"name": "depthfix", "version": __version__, "definition": b.definition.path.name,
                      "definition_format": b.definition.format, "definition_sha256": b.definition.sha256,
                      "pattern_body": "mesh (manifold3d union)" if b.pattern_is_mesh else "brep (OCCT fusion)"},
    }


def write_bundle(b: BuiltFixture, out_root: str | Path, *, force: bool = False) -> Path:
    """Write every bundle file to ``out_root/<name>/``, all or nothing.

    ``fixture.json`` is written last, with every other file's hash and its own
    content hash (:func:`depthfix.bundle.content_sha256`).

    Parameters
    ----------
    b : BuiltFixture
    out_root : path
        Parent folder of the bundle (required: a library call never writes to a default place).
    force : bool
        Replace an existing bundle (one depthfix wrote).

    Returns
    -------
    Path
        The bundle folder.
    """
    from depthfix.generator import export, instructions
    from depthfix.generator.preview import part_colors_for

    target = Path(out_root) / b.name
    meta = fixture_metadata(b)
    with atomic_directory(target, force=force, inputs=[b.definition.path, *b.definition.sources]) as tmp:
        ref, ref_labels = b.reference_mesh()
        export.write_reference_ply(ref, ref_labels, tmp / REFERENCE_FILE, part_colors_for(b.labels))
        pmesh, _ = b.print_mesh()
        export.write_stl(pmesh, tmp / "pattern.stl")
        export.write_3mf(pmesh, tmp / "pattern.3mf", name=f"{b.name} pattern")
        export.write_step(b.step_parts(), tmp / "fixture.step")
        _write_fabrication(b, tmp, ref, ref_labels)
        # from the metadata as fixture.json holds it (keys sorted), so BUILD.md can be remade from the file
        canonical = json.loads(dumps(meta))
        (tmp / "BUILD.md").write_text(instructions.build_instructions(canonical), encoding="utf-8")
        meta["files"] = _files_and_hashes(tmp)
        meta[INTEGRITY_KEY] = {"sha256": content_sha256(meta), "method": INTEGRITY_METHOD}
        atomic_write_json(tmp / FIXTURE_FILE, meta)
    return target


INTEGRITY_METHOD = ("sha256 of this file's content without 'integrity', serialised by depthfix.jsonio.dumps "
                    "(sorted keys, 2-space indent)")
"""How ``fixture.json``'s own hash is computed, recorded beside it."""


def _write_fabrication(b: BuiltFixture, folder: Path, ref: trimesh.Trimesh, labels: np.ndarray) -> None:
    from depthfix.generator import cutpreview, dxf, preview, stickers, svg

    layout = BackplateLayout.from_params(b.params)
    dxf.write_backplate_dxf(layout, folder / "backplate.dxf")
    svg.write_backplate_svg(layout, folder / "backplate.svg")
    cutpreview.write_backplate_preview(layout, folder / "backplate-preview.png")
    stickers.write_sticker_sheets(layout, b.params.marker_dictionary, folder / "stickers.pdf",
                                  folder / "stickers.svg", page=b.params.sticker_page)
    preview.write_preview(b.params, b.labels, ref, labels, folder / "preview.png")


def build_bundle(definition: Definition | str | Path, out_root: str | Path,
                 overrides: list[str] | dict[str, Any] | None = None, *, force: bool = False,
                 rotate_z_deg: float = 0.0, mirror_x: bool = False, name: str | None = None,
                 variant: dict[str, Any] | None = None, tol: Tolerances = DEFAULT_TOLERANCES,
                 limits: Limits = DEFAULT_LIMITS) -> Path:
    """Build a definition and write its bundle to ``out_root/<name>/``.

    Parameters
    ----------
    definition : Definition, name or path
    out_root : path
        Parent folder of the bundle (required).
    overrides : list of "name=value" or dict, optional
    force : bool
        Replace an existing bundle.
    rotate_z_deg, mirror_x, name, variant, tol, limits
        See :func:`build_fixture`.

    Returns
    -------
    Path
        The bundle folder.
    """
    built = build_fixture(definition, overrides, rotate_z_deg=rotate_z_deg, mirror_x=mirror_x, name=name,
                          variant=variant, tol=tol, limits=limits)
    return write_bundle(built, out_root, force=force)
