"""Read a generated bundle: ``fixture.json`` and the files it names.

``fixture.json`` is the contract between the generator and everything that
measures against its output. This module is the only reader of it, and
:mod:`depthfix.generator` is the only writer; nothing else keeps a copy of a
marker position or a pattern dimension.

Keys (schema ``depthfix.fixture/1``):

``schema``, ``name``, ``description``, ``units`` (``"mm"``), ``frame``
    Identification and the frame convention.
``dictionary``
    OpenCV dictionary name, e.g. ``"DICT_4X4_1000"``.
``front_z_mm``
    z of the backplate's front face, where the stickers sit.
``markers``
    ``[{id, position, size_mm, center_mm, corners}]``; ``corners`` is 4 x
    [x, y, z] in OpenCV order (the marker's own top-left, top-right,
    bottom-right, bottom-left), on the front face.
``window``
    ``{min: [x, y], max: [x, y]}``: the inner edge of the through-window.
``roi``
    ``{min: [x, y, z], max: [x, y, z]}``: the box of the test pattern alone.
``features``
    ``[{label, kind, params, face_label}]``.
``parts``
    ``[{name, face_label}]`` for the non-feature parts (backplate, pattern
    plate, marker regions of the backplate's front face).
``parameters``
    Every parameter used, by its ``--set`` name.
``files``
    ``{file name: sha256}`` of every other file in the bundle.
``generator``
    ``{name, version, definition, definition_sha256}``.
``integrity``
    ``{sha256, method}``: the SHA-256 of ``fixture.json``'s own content
    (:func:`content_sha256`), so an edit by hand is noticed.

:func:`load_bundle` checks the structure (every key above of the right kind,
naming the one that is not), then the integrity hash, then every file's hash.
An edited ``fixture.json`` is refused, as an edited ``reference.ply`` is:
a marker moved by hand would no longer match the stickers, the DXF and the
mesh the fixture was made from, and every result measured against it would
be silently wrong. The way to change a bundle is to regenerate it from its
parameters (``depthfix generate NAME --set ...``), where every geometric fact
lives.
"""

from __future__ import annotations

import functools
import hashlib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING, Any

import numpy as np

from depthfix import bundlecache
from depthfix.errors import DepthfixError
from depthfix.hashing import sha256_file
from depthfix.jsonio import dumps, read_object
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.meshrecord import MeshRecord, load_reference_mesh, load_reference_record

if TYPE_CHECKING:
    import trimesh

__all__ = ["FIXTURE_FILE", "INTEGRITY_KEY", "REFERENCE_FILE", "SCHEMA", "Bundle", "FeatureSpec", "MarkerSpec",
           "content_sha256", "load_bundle", "load_reference_mesh", "load_reference_record", "validate_meta"]

SCHEMA = "depthfix.fixture/1"
FIXTURE_FILE = "fixture.json"
REFERENCE_FILE = "reference.ply"
INTEGRITY_KEY = "integrity"
"""The key of ``fixture.json`` that holds its own content hash."""

_REGENERATE = "regenerate the bundle with depthfix generate (change values with --set)"


@dataclass(frozen=True)
class MarkerSpec:
    """One marker as placed on the backplate.

    Attributes
    ----------
    id : int
        Dictionary id.
    position : str
        ``"top-left"``, ``"top-right"``, ``"bottom-left"`` or ``"bottom-right"``.
    size_mm : float
        Side of the black square including its border, mm.
    corners_mm : (4, 3) float, mm
        Fixture-frame corners in OpenCV order.
    """

    id: int
    position: str
    size_mm: float
    corners_mm: np.ndarray = field(repr=False)

    @property
    def center_mm(self) -> np.ndarray:
        """(3,) float, mm: the marker's centre."""
        return self.corners_mm.mean(axis=0)


@dataclass(frozen=True)
class FeatureSpec:
    """One labelled feature of the test pattern.

    Attributes
    ----------
    label : str
        Stable name, e.g. ``"cyl-r3"``.
    kind : str
        ``"cylinder"``, ``"sphere"``, ``"plate"``, ``"box"``, ``"cone"``,
        ``"torus"`` or ``"mesh"``.
    params : dict
        Kind-specific parameters with units in their names (``radius_mm``...).
    face_label : int
        Value of the ``feature`` face property in ``reference.ply``.
    """

    label: str
    kind: str
    params: dict[str, Any]
    face_label: int


@dataclass(frozen=True, eq=False)
class Bundle:
    """A loaded bundle folder. Build one with :func:`load_bundle`."""

    root: Path
    meta: dict[str, Any] = field(repr=False)
    limits: Limits = field(default=DEFAULT_LIMITS, repr=False)

    @property
    def name(self) -> str:
        """The fixture's name."""
        return str(self.meta["name"])

    @property
    def dictionary(self) -> str:
        """OpenCV dictionary name of the markers."""
        return str(self.meta["dictionary"])

    @functools.cached_property
    def markers(self) -> tuple[MarkerSpec, ...]:
        """The markers, in ``fixture.json`` order."""
        return tuple(
            MarkerSpec(id=int(m["id"]), position=str(m["position"]), size_mm=float(m["size_mm"]),
                       corners_mm=np.asarray(m["corners"], dtype=float).reshape(4, 3))
            for m in self.meta["markers"]
        )

    def marker(self, marker_id: int) -> MarkerSpec:
        """The marker with dictionary id ``marker_id``."""
        for m in self.markers:
            if m.id == marker_id:
                return m
        raise KeyError(marker_id)

    @property
    def roi_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) min and (3,) max of the test pattern's box, mm."""
        r = self.meta["roi"]
        return np.asarray(r["min"], dtype=float), np.asarray(r["max"], dtype=float)

    @property
    def window_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """(2,) min and (2,) max of the window's inner edge in x and y, mm."""
        w = self.meta["window"]
        return np.asarray(w["min"], dtype=float), np.asarray(w["max"], dtype=float)

    @property
    def front_z_mm(self) -> float:
        """Z of the backplate's front face, mm."""
        return float(self.meta["front_z_mm"])

    @functools.cached_property
    def features(self) -> tuple[FeatureSpec, ...]:
        """The pattern's features."""
        return tuple(FeatureSpec(label=f["label"], kind=f["kind"], params=dict(f["params"]),
                                 face_label=int(f["face_label"])) for f in self.meta["features"])

    @property
    def parts(self) -> dict[str, int]:
        """``{part name: face label}`` for the non-feature parts."""
        return {p["name"]: int(p["face_label"]) for p in self.meta["parts"]}

    @property
    def feature_face_labels(self) -> np.ndarray:
        """(k,) int: the face labels that belong to the test pattern."""
        return np.array([f.face_label for f in self.features], dtype=np.int64)

    def path(self, name: str) -> Path:
        """Path of bundle file ``name``, refusing names that leave the bundle."""
        return _safe_join(self.root, name)

    @functools.cached_property
    def reference(self) -> trimesh.Trimesh:
        """The reference mesh in the fixture frame, mm, as a trimesh (imported on first use).

        ``reference.face_attributes["feature"]`` is the (m,) int face label.
        The same vertices and faces as :attr:`mesh`, which the evaluator uses.
        """
        import trimesh

        m = self.mesh
        mesh = trimesh.Trimesh(vertices=m.vertices, faces=m.faces, process=False)
        mesh.face_attributes["feature"] = m.face_labels
        return mesh

    @functools.cached_property
    def mesh(self) -> MeshRecord:
        """The reference mesh as arrays (:class:`~depthfix.meshrecord.MeshRecord`), read without trimesh."""
        return load_reference_record(self.path(REFERENCE_FILE), self.limits)

    @property
    def face_labels(self) -> np.ndarray:
        """(m,) int: the ``feature`` property of each reference face."""
        return self.mesh.face_labels


def _safe_join(root: Path, name: str) -> Path:
    p = PurePosixPath(name)
    if p.is_absolute() or ".." in p.parts or "\\" in name or not p.parts:
        raise DepthfixError(f"fixture.json names a file outside its bundle: {name!r}",
                            hint="bundle file names must be plain relative names; regenerate the bundle")
    return root.joinpath(*p.parts)


_REQUIRED_KEYS = ("schema", "name", "dictionary", "markers", "roi", "window", "features", "parts",
                  "parameters", "files", "front_z_mm", INTEGRITY_KEY)


def content_sha256(meta: dict[str, Any]) -> str:
    """SHA-256 of ``fixture.json``'s content without its ``integrity`` key.

    The content is serialised canonically (:func:`depthfix.jsonio.dumps`:
    sorted keys, fixed indent), so the hash ignores whitespace and key order
    but not a changed value.

    >>> content_sha256({"a": 1, "integrity": {"sha256": "x"}}) == content_sha256({"a": 1})
    True
    >>> content_sha256({"a": 1}) == content_sha256({"a": 2})
    False
    """
    body = {k: v for k, v in meta.items() if k != INTEGRITY_KEY}
    return hashlib.sha256(dumps(body).encode("utf-8")).hexdigest()


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _is_vector(v: Any, n: int) -> bool:
    return isinstance(v, list) and len(v) == n and all(_is_number(x) for x in v)


def _is_label(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 1 << 31


def _box_problems(meta: dict[str, Any], key: str, n: int) -> list[str]:
    box = meta[key]
    if not isinstance(box, dict):
        return [f"{key} must be an object {{min, max}}, not {type(box).__name__}"]
    bad = [f"{key}.{end} must be {n} finite numbers" for end in ("min", "max") if not _is_vector(box.get(end), n)]
    if not bad and any(a > b for a, b in zip(box["min"], box["max"], strict=True)):
        bad.append(f"{key}.min must not exceed {key}.max")
    return bad


def _objects(items: list[Any], key: str, out: list[str]) -> list[tuple[str, dict[str, Any]]]:
    """``(key[i], item)`` for the items that are objects; a problem in ``out`` for each that is not."""
    good = []
    for i, item in enumerate(items):
        if isinstance(item, dict):
            good.append((f"{key}[{i}]", item))
        else:
            out.append(f"{key}[{i}] must be an object, not {type(item).__name__}")
    return good


def _marker_problems(markers: Any) -> list[str]:
    if not isinstance(markers, list) or not markers:
        return [f"markers must be a non-empty list, not {type(markers).__name__}"]
    out: list[str] = []
    for where, m in _objects(markers, "markers", out):
        if not _is_label(m.get("id")):
            out.append(f"{where}.id must be a whole number of 0 or more" if "id" in m else f"{where} has no id")
        if not isinstance(m.get("position"), str):
            out.append(f"{where}.position must be text (top-left, top-right, bottom-left, bottom-right)")
        if not (_is_number(m.get("size_mm")) and m["size_mm"] > 0):
            out.append(f"{where}.size_mm must be a positive number")
        corners = m.get("corners")
        if not (isinstance(corners, list) and len(corners) == 4 and all(_is_vector(c, 3) for c in corners)):
            out.append(f"{where}.corners must be 4 corners of 3 finite numbers (x, y, z mm)")
    ids = [m.get("id") for m in markers if isinstance(m, dict) and _is_label(m.get("id"))]
    if len(set(ids)) != len(ids):
        out.append("markers: an id is used twice")
    return out


def _feature_problems(features: Any, parts: Any) -> list[str]:
    out = []
    if not isinstance(features, list):
        out.append(f"features must be a list, not {type(features).__name__}")
        features = []
    for where, f in _objects(features, "features", out):
        for key, ok, what in (("label", isinstance(f.get("label"), str) and f.get("label"), "non-empty text"),
                              ("kind", isinstance(f.get("kind"), str), "text"),
                              ("params", isinstance(f.get("params"), dict), "an object"),
                              ("face_label", _is_label(f.get("face_label")), "a whole number of 0 or more")):
            if not ok:
                out.append(f"{where}.{key} must be {what}" if key in f else f"{where} has no {key}")
    if not isinstance(parts, list):
        out.append(f"parts must be a list, not {type(parts).__name__}")
        parts = []
    for i, p in enumerate(parts):
        if not (isinstance(p, dict) and isinstance(p.get("name"), str) and _is_label(p.get("face_label"))):
            out.append(f"parts[{i}] must be an object {{name: text, face_label: whole number}}")
    return out


def _parameter_problems(params: Any) -> list[str]:
    if not isinstance(params, dict):
        return [f"parameters must be an object, not {type(params).__name__}"]
    out = []
    for k, v in params.items():
        if k.endswith("_mm") and not (_is_number(v) or (isinstance(v, list) and all(_is_number(x) for x in v))):
            out.append(f"parameters.{k} must be a finite number (or a list of them), mm")
    return out


def _file_problems(files: Any) -> list[str]:
    if not isinstance(files, dict) or REFERENCE_FILE not in files:
        return [f"files must be an object {{name: sha256}} that lists {REFERENCE_FILE}"]
    return [f"files[{name!r}] must be a sha256 (64 hex digits)" for name, digest in files.items()
            if not (isinstance(digest, str) and re.fullmatch(r"[0-9a-f]{64}", digest))]


def validate_meta(meta: dict[str, Any]) -> list[str]:
    """What is malformed in a ``fixture.json`` object, one message per key path; empty if fine.

    >>> validate_meta({"markers": [{"id": 231}], "front_z_mm": "six"})
    ['lacks schema, name, dictionary, roi, window, features, parts, parameters, files, integrity']
    """
    missing = [k for k in _REQUIRED_KEYS if k not in meta]
    if missing:
        return [f"lacks {', '.join(missing)}"]
    out = []
    for key in ("schema", "name", "dictionary"):
        if not isinstance(meta[key], str) or not meta[key]:
            out.append(f"{key} must be non-empty text, not {type(meta[key]).__name__}")
    if not _is_number(meta["front_z_mm"]):
        out.append(f"front_z_mm must be a finite number, not {type(meta['front_z_mm']).__name__}")
    out += _marker_problems(meta["markers"])
    out += _box_problems(meta, "window", 2) + _box_problems(meta, "roi", 3)
    out += _feature_problems(meta["features"], meta["parts"])
    out += _parameter_problems(meta["parameters"]) + _file_problems(meta["files"])
    integrity = meta[INTEGRITY_KEY]
    if not (isinstance(integrity, dict) and isinstance(integrity.get("sha256"), str)):
        out.append(f"{INTEGRITY_KEY} must be an object with a sha256")
    for key in ("variant", "reference_mesh", "print", "generator"):
        if key in meta and not isinstance(meta[key], dict):
            out.append(f"{key} must be an object, not {type(meta[key]).__name__}")
    return out


def load_bundle(path: str | Path, verify: bool = True, limits: Limits = DEFAULT_LIMITS) -> Bundle:
    """Load a bundle folder (or its ``fixture.json``).

    Parameters
    ----------
    path : path
        The bundle folder, or its ``fixture.json``.
    verify : bool
        Check ``fixture.json``'s own content hash and every file's SHA-256
        against it. Without it only the structure is checked (for tools that
        inspect a damaged bundle; never for measuring).
    limits : Limits
        Bounds ``reference.ply`` (checked from its header when it is read).

    Raises
    ------
    DepthfixError
        For a missing or malformed ``fixture.json`` (naming every key that is
        missing or of the wrong kind), one edited since it was generated, an
        unsafe file name, or a file whose hash does not match.

    Notes
    -----
    A verified bundle is kept (:mod:`depthfix.bundlecache`): loading the same
    folder again, unchanged, returns the same object, with the reference mesh
    and distance structures it has built.

    Examples
    --------
    >>> b = load_bundle(bundle_path)
    >>> b.name, [m.id for m in b.markers]
    ('vertical-cylinders', [231, 123, 114, 141])
    """
    path = Path(path)
    root = path.parent if path.name == FIXTURE_FILE else path
    meta_path = root / FIXTURE_FILE
    if not meta_path.is_file():
        raise DepthfixError(f"{root} is not a bundle: {FIXTURE_FILE} not found",
                            hint="pass the folder written by depthfix generate")
    meta_digest = sha256_file(meta_path) if verify else ""
    cached = bundlecache.lookup(root, limits, meta_digest) if verify else None
    if cached is not None:
        return cached
    meta = read_object(meta_path, "bundle file", hint=_REGENERATE)
    schema = meta.get("schema")
    if "schema" in meta and schema != SCHEMA:
        raise DepthfixError(f"{meta_path} has schema {schema!r}; this depthfix reads {SCHEMA!r}",
                            hint="regenerate the bundle with this version")
    problems = validate_meta(meta)
    if problems:
        raise DepthfixError(f"{meta_path} is malformed ({len(problems)} problem{'s' if len(problems) > 1 else ''})",
                            problems=problems, hint=_REGENERATE)
    bundle = Bundle(root=root, meta=meta, limits=limits)
    paths = {name: bundle.path(name) for name in sorted(meta["files"])}
    if not verify:
        return bundle
    if content_sha256(meta) != meta[INTEGRITY_KEY]["sha256"]:
        raise DepthfixError(f"{meta_path} was edited after depthfix generate wrote it: its content no longer matches "
                            f"the sha256 recorded in it under '{INTEGRITY_KEY}'",
                            hint="markers, window, roi and features are derived from the parameters; "
                                 + _REGENERATE + ", or restore the original fixture.json")
    for name, p in paths.items():
        if not p.is_file():
            raise DepthfixError(f"bundle file {p} is missing", hint="copy the whole bundle folder")
        actual = sha256_file(p)
        digest = meta["files"][name]
        if actual != digest:
            raise DepthfixError(f"bundle file {name} does not match fixture.json (sha256 {actual[:12]}..., "
                                f"expected {digest[:12]}...)",
                                hint="the file was edited or corrupted; regenerate the bundle")
    bundlecache.remember(root, limits, meta_digest, {FIXTURE_FILE: meta_path, **paths}, bundle)
    return bundle
