"""As-built references: what the printed part measures, instead of what was drawn.

A print is off by about 0.1 mm, so a sphere's size error against its nominal
diameter is partly the printer's. Two ways to measure against the part as
built:

``--as-built FILE`` (:func:`read_as_built`)
    A TOML file of caliper or CMM values, by feature label (mm, degrees)::

        fixture = "spheres"               # optional: refused if it names another bundle
        instrument = "caliper"            # optional, recorded
        [features.sphere-d38]
        diameter_mm = 38.12               # spheres and cylinders
        center_mm = [-20.0, 19.0, 28.41]  # optional (CMM), fixture frame
        [features."plate+45"]
        angle_deg = 45.3                  # plates: the turn about +y
        [markers.231]
        offset_mm = [0.3, -0.2]           # sticker placed off its etched square, x and y
        rotation_deg = 0.4                # optional, about +z
        [[spacing]]
        features = ["sphere-d38", "sphere-d28"]
        distance_mm = 40.05               # a measured centre distance

    :func:`references` then gives each feature's reference values with their
    source (``nominal`` or ``as-built``) for the fits' size, spacing and angle
    errors, and :func:`marker_corners` the sticker corners as placed.

Scans of the printed part (``--reference``) are registered by
:mod:`depthfix.evaluator.references.scan`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bounds import check_number
from depthfix.bundle import Bundle
from depthfix.errors import DepthfixError, ParameterError
from depthfix.hashing import sha256_file
from depthfix.limits import DEFAULT_LIMITS, Limits

__all__ = ["AsBuilt", "FeatureReference", "marker_corners", "nominal_references", "read_as_built", "references"]

_KINDS_WITH_SIZE = ("sphere", "cylinder")
_FEATURE_KEYS = {"sphere": ("diameter_mm", "center_mm"), "cylinder": ("diameter_mm", "center_mm"),
                 "plate": ("angle_deg",)}
_TOP_KEYS = ("fixture", "instrument", "date", "operator", "notes", "features", "markers", "spacing")
_NEAR_NOMINAL = 0.2
"""An as-built value may differ from its nominal by this fraction (a print is off by tenths of a millimetre;
a value in metres, a radius for a diameter or a typo is not); a centre by this fraction of the diameter."""
_NEAR_NOMINAL_DEG = 1.0
"""The least allowed as-built angle deviation, degrees (20 % of a 0 degree plate would be none)."""


@dataclass(frozen=True, eq=False)
class FeatureReference:
    """The values a feature's fit is compared with.

    Attributes
    ----------
    label, kind : str
    diameter_mm : float or None, mm
        Spheres and cylinders.
    center_mm : (3,) float or None, mm
        Sphere centre; a point on a cylinder's axis; a plate's front-face centre.
    axis : (3,) float or None
        A cylinder's axis.
    normal : (3,) float or None
        A plate's front-face normal.
    angle_deg : float or None, degrees
        A plate's turn about +y.
    sources : mapping
        ``{field: "nominal" | "as-built"}`` for each field given.
    """

    label: str
    kind: str
    diameter_mm: float | None = None
    center_mm: np.ndarray | None = field(default=None, repr=False)
    axis: np.ndarray | None = field(default=None, repr=False)
    normal: np.ndarray | None = field(default=None, repr=False)
    angle_deg: float | None = None
    sources: Mapping[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The reference as recorded beside a fit."""
        out: dict[str, Any] = {}
        for name in ("diameter_mm", "angle_deg"):
            if getattr(self, name) is not None:
                out[name] = float(getattr(self, name))
        for name in ("center_mm", "axis", "normal"):
            v = getattr(self, name)
            if v is not None:
                out[name] = [float(x) for x in v]
        out["sources"] = dict(self.sources)
        return out


def nominal_references(bundle: Bundle) -> dict[str, FeatureReference]:
    """``{label: FeatureReference}`` from the bundle's feature parameters (spheres, cylinders, plates)."""
    out = {}
    for f in bundle.features:
        p = f.params
        if f.kind in _KINDS_WITH_SIZE and "radius_mm" in p:
            ref = FeatureReference(f.label, f.kind, diameter_mm=2.0 * float(p["radius_mm"]),
                                   center_mm=np.asarray(p.get("center_mm"), dtype=float) if "center_mm" in p else None,
                                   axis=np.asarray(p["axis"], dtype=float) if "axis" in p else None)
        elif f.kind == "plate" and "normal" in p:
            n = np.asarray(p["normal"], dtype=float)
            ref = FeatureReference(f.label, f.kind, center_mm=np.asarray(p.get("center_mm", [0, 0, 0]), dtype=float),
                                   normal=n / np.linalg.norm(n),
                                   angle_deg=float(p["angle_deg"]) if "angle_deg" in p else None)
        else:
            continue
        given = [k for k in ("diameter_mm", "center_mm", "axis", "normal", "angle_deg") if getattr(ref, k) is not None]
        out[f.label] = replace(ref, sources={k: "nominal" for k in given})
    return out


@dataclass(frozen=True, eq=False)
class AsBuilt:
    """A parsed ``--as-built`` file (see the module docstring).

    Attributes
    ----------
    path : Path
    sha256 : str
    features : mapping
        ``{label: {key: value}}`` with ``diameter_mm``, ``center_mm`` (3,),
        ``angle_deg``.
    markers : mapping
        ``{marker id: (offset_mm (2,), rotation_deg)}``.
    spacing : mapping
        ``{(label a, label b) sorted: distance_mm}``.
    meta : mapping
        ``fixture``, ``instrument``, ``date``, ``operator``, ``notes`` as given.
    """

    path: Path
    sha256: str
    features: Mapping[str, Mapping[str, Any]]
    markers: Mapping[int, tuple[np.ndarray, float]]
    spacing: Mapping[tuple[str, str], float]
    meta: Mapping[str, str]

    def to_json(self) -> dict[str, Any]:
        """What ``result.json`` records of the file and the values it gave."""
        feats = {k: {kk: (list(map(float, vv)) if isinstance(vv, np.ndarray) else vv) for kk, vv in v.items()}
                 for k, v in self.features.items()}
        return {"path": str(self.path), "sha256": self.sha256, "features": feats,
                "markers": {str(k): {"offset_mm": [float(x) for x in v[0]], "rotation_deg": v[1]}
                            for k, v in self.markers.items()},
                "spacing": [{"features": list(k), "distance_mm": v} for k, v in self.spacing.items()],
                **dict(self.meta)}


def _vector(where: str, value: Any, n: int) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise DepthfixError(f"{where} must be a list of {n} numbers, got {value!r}")
    return np.array([check_number(f"{where}[{i}]", v, low=-1000, high=1000) for i, v in enumerate(value)])


def read_as_built(path: str | Path, bundle: Bundle, limits: Limits = DEFAULT_LIMITS) -> AsBuilt:
    """Read and check an as-built TOML file against a bundle.

    Parameters
    ----------
    path : path
    bundle : Bundle
        The labels and marker ids it may name.
    limits : Limits
        ``max_definition_bytes`` bounds the file.

    Raises
    ------
    DepthfixError
        An unreadable or malformed file, a value out of range, a key that
        does not apply to the feature's kind, or labels or marker ids the
        bundle lacks (naming those that exist).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > limits.max_definition_bytes:
            raise DepthfixError(f"as-built file {path} is {size:,} bytes; "
                                f"at most {limits.max_definition_bytes:,} bytes")
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DepthfixError(f"as-built file {path} not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise DepthfixError(f"cannot read as-built file {path}: {exc}",
                            hint="it must be TOML; see depthfix.evaluator.references.asbuilt for the format") from None
    try:
        return _parse(path, doc, bundle)
    except ParameterError as exc:
        raise DepthfixError(f"as-built file {path}: {exc}") from None


def _parse(path: Path, doc: dict[str, Any], bundle: Bundle) -> AsBuilt:
    unknown = [k for k in doc if k not in _TOP_KEYS]
    if unknown:
        raise DepthfixError(f"as-built file {path} has unknown keys {', '.join(unknown)}",
                            hint="known keys: " + ", ".join(_TOP_KEYS))
    meta = {k: str(doc[k]) for k in ("fixture", "instrument", "date", "operator", "notes") if k in doc}
    if "fixture" in meta and meta["fixture"] != bundle.name:
        raise DepthfixError(f"as-built file {path} is for fixture {meta['fixture']!r}, not {bundle.name!r}",
                            hint="give the file measured on this fixture's print")
    kinds = {f.label: f.kind for f in bundle.features}
    feats_in = doc.get("features", {})
    if not isinstance(feats_in, dict):
        raise DepthfixError(f"as-built file {path}: [features] must be a table of feature labels")
    missing = [k for k in feats_in if k not in kinds]
    if missing:
        raise DepthfixError(f"as-built file {path} names feature{'s' if len(missing) > 1 else ''} "
                            f"{', '.join(map(repr, missing))} that fixture {bundle.name!r} lacks",
                            hint="its features: " + ", ".join(kinds))
    features: dict[str, dict[str, Any]] = {}
    for label, values in feats_in.items():
        kind = kinds[label]
        allowed = _FEATURE_KEYS.get(kind, ())
        if not isinstance(values, dict) or not values:
            raise DepthfixError(f"as-built file {path}: [features.{label}] must give at least one of "
                                f"{', '.join(allowed) or 'nothing (no as-built values for a ' + kind + ')'}")
        bad = [k for k in values if k not in allowed]
        if bad:
            raise DepthfixError(f"as-built file {path}: {label} is a {kind}; {', '.join(bad)} do not apply",
                                hint=f"a {kind} takes {', '.join(allowed)}" if allowed
                                else f"no as-built values exist for a {kind}")
        out: dict[str, Any] = {}
        where = f"features.{label}"
        if "diameter_mm" in values:
            out["diameter_mm"] = check_number(f"{where}.diameter_mm", values["diameter_mm"], low=0, high=1000,
                                              low_open=True)
        if "center_mm" in values:
            out["center_mm"] = _vector(f"{where}.center_mm", values["center_mm"], 3)
        if "angle_deg" in values:
            out["angle_deg"] = check_number(f"{where}.angle_deg", values["angle_deg"], low=-180, high=180)
        features[label] = out
    markers = _markers(path, doc.get("markers", {}), bundle)
    spacing = _spacing(path, doc.get("spacing", []), kinds)
    _check_near_nominal(path, features, spacing, nominal_references(bundle))
    return AsBuilt(path=path, sha256=sha256_file(path), features=features, markers=markers, spacing=spacing,
                   meta=meta)


def _check_near_nominal(path: Path, features: Mapping[str, Mapping[str, Any]],
                        spacing: Mapping[tuple[str, str], float], nominal: Mapping[str, FeatureReference]) -> None:
    """Refuse an as-built value more than ``_NEAR_NOMINAL`` off its nominal, naming the nominal."""
    def refuse(where: str, value: Any, nominal_text: str, off: str) -> None:
        raise DepthfixError(f"as-built file {path}: {where} = {value} is {off} its nominal {nominal_text} (at most "
                            f"{100 * _NEAR_NOMINAL:g} %)", hint="give the value measured on the print, in mm and "
                                                                "degrees; a print is off by tenths of a millimetre")

    pct = f"±{100 * _NEAR_NOMINAL:g} %"
    for label, values in features.items():
        ref = nominal.get(label)
        if ref is None:
            continue
        where = f"features.{label}"
        d = values.get("diameter_mm")
        if d is not None and ref.diameter_mm and abs(d / ref.diameter_mm - 1.0) > _NEAR_NOMINAL:
            refuse(f"{where}.diameter_mm", f"{d:g}", f"{ref.diameter_mm:g} mm",
                   f"{100 * (d / ref.diameter_mm - 1):+.1f} % off")
        c = values.get("center_mm")
        if c is not None and ref.center_mm is not None and ref.diameter_mm:
            moved = float(np.linalg.norm(np.asarray(c) - ref.center_mm))
            if moved > _NEAR_NOMINAL * ref.diameter_mm:
                refuse(f"{where}.center_mm", np.asarray(c).tolist(), f"{ref.center_mm.tolist()} mm",
                       f"{moved:.3g} mm (more than {pct} of its {ref.diameter_mm:g} mm diameter) from")
        a = values.get("angle_deg")
        if a is not None and ref.angle_deg is not None:
            allowed = max(_NEAR_NOMINAL * abs(ref.angle_deg), _NEAR_NOMINAL_DEG)
            if abs(a - ref.angle_deg) > allowed:
                refuse(f"{where}.angle_deg", f"{a:g}", f"{ref.angle_deg:g} deg",
                       f"{a - ref.angle_deg:+.3g} deg (more than {allowed:g} deg) off")
    for i, ((la, lb), dist) in enumerate(spacing.items()):
        ca, cb = nominal[la].center_mm, nominal[lb].center_mm
        if ca is None or cb is None:
            continue
        nd = float(np.linalg.norm(ca - cb))
        if abs(dist / nd - 1.0) > _NEAR_NOMINAL:
            refuse(f"spacing[{i}].distance_mm ({la} to {lb})", f"{dist:g}", f"{nd:.4g} mm",
                   f"{100 * (dist / nd - 1):+.1f} % off")


def _markers(path: Path, table: Any, bundle: Bundle) -> dict[int, tuple[np.ndarray, float]]:
    if not isinstance(table, dict):
        raise DepthfixError(f"as-built file {path}: [markers] must be a table of marker ids")
    ids = [m.id for m in bundle.markers]
    out = {}
    for key, values in table.items():
        try:
            mid = int(key)
        except ValueError:
            mid = None
        if mid not in ids:
            raise DepthfixError(f"as-built file {path} names marker {key!r} that fixture {bundle.name!r} lacks",
                                hint="its markers: " + ", ".join(map(str, ids)))
        if not isinstance(values, dict) or not set(values) <= {"offset_mm", "rotation_deg"} or not values:
            raise DepthfixError(f"as-built file {path}: [markers.{key}] takes offset_mm = [x, y] and rotation_deg")
        off = _vector(f"markers.{key}.offset_mm", values.get("offset_mm", [0.0, 0.0]), 2)
        if np.abs(off).max() > 50:
            raise DepthfixError(f"as-built file {path}: markers.{key}.offset_mm {off.tolist()} is over 50 mm",
                                hint="give the sticker's offset from its etched square, in mm")
        rot = check_number(f"markers.{key}.rotation_deg", values.get("rotation_deg", 0.0), low=-45, high=45)
        out[mid] = (off, rot)
    return out


def _spacing(path: Path, entries: Any, kinds: Mapping[str, str]) -> dict[tuple[str, str], float]:
    if not isinstance(entries, list):
        raise DepthfixError(f"as-built file {path}: spacing must be an array of tables ([[spacing]])")
    out = {}
    spheres = [k for k, v in kinds.items() if v == "sphere"]
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or set(e) != {"features", "distance_mm"}:
            raise DepthfixError(f"as-built file {path}: spacing entry {i + 1} takes features = [a, b] and "
                                "distance_mm")
        pair = e["features"]
        if not (isinstance(pair, list) and len(pair) == 2 and all(p in spheres for p in pair) and pair[0] != pair[1]):
            raise DepthfixError(f"as-built file {path}: spacing entry {i + 1} must name two different spheres, "
                                f"got {pair!r}", hint="its spheres: " + (", ".join(spheres) or "none"))
        out[tuple(sorted(pair))] = check_number(f"spacing[{i}].distance_mm", e["distance_mm"], low=0, high=1000,
                                                low_open=True)
    return out


def references(bundle: Bundle, as_built: AsBuilt | None = None) -> dict[str, FeatureReference]:
    """Each feature's reference values: nominal, replaced by the as-built ones given.

    A plate's as-built ``angle_deg`` also turns its reference normal about +y
    (``(sin a, 0, cos a)``, the built-in plates' convention).
    """
    refs = nominal_references(bundle)
    if as_built is None:
        return refs
    for label, values in as_built.features.items():
        ref = refs.get(label)
        if ref is None:
            continue
        changes: dict[str, Any] = {}
        for key, v in values.items():
            changes[key] = v
        if "angle_deg" in values:
            a = math.radians(values["angle_deg"])
            changes["normal"] = np.array([math.sin(a), 0.0, math.cos(a)])
        sources = dict(ref.sources)
        sources.update({k: "as-built" for k in changes})
        refs[label] = replace(ref, **changes, sources=sources)
    return refs


def marker_corners(bundle: Bundle, as_built: AsBuilt | None = None) -> dict[int, np.ndarray]:
    """``{marker id: (4, 3) corners, mm}`` as placed: each sticker turned and shifted by its as-built values."""
    out = {}
    for m in bundle.markers:
        c = m.corners_mm.copy()
        if as_built is not None and m.id in as_built.markers:
            off, rot = as_built.markers[m.id]
            a = math.radians(rot)
            rz = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            centre = c[:, :2].mean(axis=0)
            c[:, :2] = (c[:, :2] - centre) @ rz.T + centre + off
        out[m.id] = c
    return out
