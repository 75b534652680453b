"""Shared fixture parameters: backplate, markers, pattern plate, fabrication.

Every built-in and custom fixture uses these, with the published Root AI
defaults (see ``rootai-fixture-geometry.md``). Each field can be overridden
from the command line by its name, ``--set marker_size_mm=30`` (the ``_mm``
suffix may be left off: ``--set marker_size=30``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, fields
from typing import Any

from depthfix.errors import DepthfixError
from depthfix.tolerances import DEFAULT_TOLERANCES

__all__ = ["POSITIONS", "FixtureParams", "parse_value", "split_overrides"]

POSITIONS = ("top-left", "top-right", "bottom-left", "bottom-right")
"""Marker positions, in the order of :attr:`FixtureParams.marker_ids`."""


@dataclass(frozen=True)
class FixtureParams:
    """The backplate, markers and pattern plate shared by every fixture.

    All lengths are in mm, in the fixture frame: origin at the centre of the
    backplate's back face, +x right, +y up, +z toward the camera.

    Attributes
    ----------
    plate_width_mm, plate_height_mm : float
        Backplate outline (x and y), mm. Published: 173.6 x 101.6.
    plate_thickness_mm : float
        Backplate thickness, mm; its front face is z = this. Published: 6.35 (1/4 in).
    plate_corner_radius_mm : float
        Backplate outline corner radius, mm. Published: 4.
    window_width_mm, window_height_mm : float
        Central through-window of both plates, mm. Published: 82.55 x 82.55.
    hole_diameter_mm : float
        Screw holes through both plates, mm. Published: 3.0 (M3).
    hole_offset_x_mm, hole_offset_y_mm : float
        Holes sit at (+-x, +-y), mm. Published: 44.775, 44.775.
    kerf_mm : float
        Laser kerf width, mm; DXF/SVG cut paths are offset by half of it so
        the parts come out at nominal size. Default 0 (no compensation).
    marker_dictionary : str
        OpenCV ArUco dictionary name. Published: DICT_4X4_1000.
    marker_ids : tuple of int
        Ids at top-left, top-right, bottom-left, bottom-right. Published:
        231, 123, 114, 141.
    marker_size_mm : float
        Side of each marker's black square including its border, mm. Published: 20.
    marker_offset_x_mm, marker_offset_y_mm : float
        Marker centres sit at (+-x, +-y), mm. Published: 68.8, 31.28.
    pattern_plate_width_mm, pattern_plate_height_mm : float
        3D-printed pattern plate outline, mm. Published: 101.6 x 101.6.
    pattern_plate_thickness_mm : float
        Pattern plate thickness, mm; it spans z = plate_thickness to
        plate_thickness + this. Published: 3.
    pattern_plate_corner_radius_mm : float
        Pattern plate corner radius, mm. Published: 4.
    min_feature_thickness_mm : float
        Thinnest printable feature, mm (about two nozzle widths).
    max_print_height_mm : float
        Tallest part the printer builds, mm.
    chordal_deviation_mm : float
        Largest gap between the exact surface and the reference mesh, mm.
    supports : bool
        The printer may add support material (the published fixtures were
        printed with soluble support). With ``false`` every feature that
        overhangs more than ``max_overhang_deg`` is refused.
    max_overhang_deg : float
        Steepest overhang the printer bridges without support, degrees from
        vertical (a face whose normal points more than this below the
        horizontal needs support). Default 45.
    sticker_page : str
        Paper of the sticker sheet: ``"A4"`` or ``"Letter"``.
    """

    plate_width_mm: float = 173.6
    plate_height_mm: float = 101.6
    plate_thickness_mm: float = 6.35
    plate_corner_radius_mm: float = 4.0
    window_width_mm: float = 82.55
    window_height_mm: float = 82.55
    hole_diameter_mm: float = 3.0
    hole_offset_x_mm: float = 44.775
    hole_offset_y_mm: float = 44.775
    kerf_mm: float = 0.0
    marker_dictionary: str = "DICT_4X4_1000"
    marker_ids: tuple[int, ...] = (231, 123, 114, 141)
    marker_size_mm: float = 20.0
    marker_offset_x_mm: float = 68.8
    marker_offset_y_mm: float = 31.28
    pattern_plate_width_mm: float = 101.6
    pattern_plate_height_mm: float = 101.6
    pattern_plate_thickness_mm: float = 3.0
    pattern_plate_corner_radius_mm: float = 4.0
    min_feature_thickness_mm: float = DEFAULT_TOLERANCES.min_feature_thickness_mm
    max_print_height_mm: float = 200.0
    chordal_deviation_mm: float = DEFAULT_TOLERANCES.chordal_deviation_mm
    supports: bool = True
    max_overhang_deg: float = 45.0
    sticker_page: str = "A4"

    # ------------------------------------------------------------------ derived
    @property
    def front_z_mm(self) -> float:
        """Z of the backplate's front face (where the stickers sit), mm."""
        return self.plate_thickness_mm

    @property
    def pattern_back_z_mm(self) -> float:
        """Z of the pattern plate's back face, mm (= the backplate's front face)."""
        return self.plate_thickness_mm

    @property
    def pattern_front_z_mm(self) -> float:
        """Z of the pattern plate's front face, mm."""
        return self.plate_thickness_mm + self.pattern_plate_thickness_mm

    @property
    def window_half_mm(self) -> tuple[float, float]:
        """Half the window's width and height, mm."""
        return self.window_width_mm / 2, self.window_height_mm / 2

    @property
    def hole_centers_mm(self) -> tuple[tuple[float, float], ...]:
        """(x, y) of the four screw holes, mm."""
        hx, hy = self.hole_offset_x_mm, self.hole_offset_y_mm
        return ((-hx, hy), (hx, hy), (-hx, -hy), (hx, -hy))

    @property
    def marker_centers_mm(self) -> tuple[tuple[float, float], ...]:
        """(x, y) of the marker centres in :data:`POSITIONS` order, mm."""
        mx, my = self.marker_offset_x_mm, self.marker_offset_y_mm
        return ((-mx, my), (mx, my), (-mx, -my), (mx, -my))

    def marker_corners_mm(self) -> list[list[list[float]]]:
        """Each marker's 4 corners [x, y, z] in OpenCV order, mm.

        The markers sit upright (their top edge toward +y), so OpenCV's order
        (the marker's own top-left, top-right, bottom-right, bottom-left) is
        (-x, +y), (+x, +y), (+x, -y), (-x, -y) about each centre.
        """
        h = self.marker_size_mm / 2
        z = self.front_z_mm
        return [[[cx - h, cy + h, z], [cx + h, cy + h, z], [cx + h, cy - h, z], [cx - h, cy - h, z]]
                for cx, cy in self.marker_centers_mm]

    # ------------------------------------------------------------ overrides
    @classmethod
    def names(cls) -> list[str]:
        """The ``--set`` names of every parameter."""
        return [f.name for f in fields(cls)]

    def replace(self, overrides: dict[str, Any]) -> FixtureParams:
        """A copy with ``overrides`` applied (already-typed values)."""
        return dataclasses.replace(self, **overrides)

    def to_json(self) -> dict[str, Any]:
        """Every parameter by its ``--set`` name."""
        return {n: (list(v) if isinstance(v := getattr(self, n), tuple) else v) for n in self.names()}

    def validate(self) -> list[str]:
        """Problems with the values themselves (not with a pattern); empty if fine."""
        problems = []
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_mm") and isinstance(v, float) and not math.isfinite(v):
                problems.append(f"{f.name} = {v} is not a finite number")
            elif f.name.endswith("_mm") and isinstance(v, float) and v <= 0 and f.name != "kerf_mm":
                problems.append(f"{f.name} = {v:g} must be positive")
        if self.sticker_page not in ("A4", "Letter"):
            problems.append(f"sticker_page = {self.sticker_page!r} must be A4 or Letter")
        if not (math.isfinite(self.max_overhang_deg) and 0 < self.max_overhang_deg < 90):
            problems.append(f"max_overhang_deg = {self.max_overhang_deg:g} must be between 0 and 90 degrees")
        if self.kerf_mm < 0:
            problems.append(f"kerf_mm = {self.kerf_mm:g} must not be negative")
        if len(self.marker_ids) != 4:
            problems.append(f"marker_ids needs 4 ids (top-left, top-right, bottom-left, bottom-right), "
                            f"got {len(self.marker_ids)}")
        return problems


def _scalar(text: str, default: Any) -> Any:
    if isinstance(default, bool):
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(text)
    if isinstance(default, int):
        return int(text)
    if isinstance(default, float):
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(text)
        return value
    if isinstance(default, str):
        return text
    raise TypeError(type(default).__name__)


def parse_value(name: str, text: str, default: Any) -> Any:
    """Parse ``text`` as the type of ``default`` for parameter ``name``.

    Numbers take plain decimal notation; sequences take comma-separated
    values (``1,2,3``) or JSON (``[1, 2, 3]``).
    """
    is_seq = isinstance(default, list | tuple)
    proto = (default[0] if len(default) else 0.0) if is_seq else default
    kind = f"comma-separated list of {type(proto).__name__}" if is_seq else type(default).__name__
    try:
        if not is_seq:
            return _scalar(text, default)
        items = json.loads(text) if text.strip().startswith("[") else [t for t in text.split(",") if t.strip()]
        if not isinstance(items, list):
            raise ValueError(text)
        values = [_scalar(str(i).strip(), proto) for i in items]
        return tuple(values) if isinstance(default, tuple) else values
    except (ValueError, json.JSONDecodeError):
        raise DepthfixError(f"--set {name}={text}: expected a {kind}",
                            hint=f"for example --set {name}={_example(default)}") from None
    except TypeError:
        raise DepthfixError(f"parameter {name} cannot be set from the command line") from None


def _example(default: Any) -> str:
    if isinstance(default, list | tuple):
        return ",".join(str(v) for v in default)
    return str(default)


def split_overrides(pairs: list[str] | dict[str, Any], pattern_defaults: dict[str, Any],
                    base: FixtureParams) -> tuple[FixtureParams, dict[str, Any]]:
    """Apply ``--set k=v`` overrides to the shared and the pattern parameters.

    Parameters
    ----------
    pairs : list of "k=v" or dict
        Overrides; a dict's values may already be typed.
    pattern_defaults : dict
        The definition's own parameters and their defaults.
    base : FixtureParams
        The shared parameters before overrides (the definition may change
        the published defaults).

    Returns
    -------
    (FixtureParams, dict)
        The shared parameters and the pattern parameters.

    Raises
    ------
    DepthfixError
        For an unknown name (listing the known ones) or a malformed value.
    """
    items = pairs.items() if isinstance(pairs, dict) else [_split_pair(p) for p in pairs]
    shared_names = set(FixtureParams.names())
    shared: dict[str, Any] = {}
    pattern = dict(pattern_defaults)
    for key, raw in items:
        name = key if key in shared_names or key in pattern_defaults else None
        if name is None and f"{key}_mm" in shared_names | set(pattern_defaults):
            name = f"{key}_mm"
        if name is None:
            known = sorted(shared_names | set(pattern_defaults))
            raise DepthfixError(f"unknown parameter {key!r}", hint="known parameters: " + ", ".join(known))
        default = getattr(base, name) if name in shared_names else pattern_defaults[name]
        value = parse_value(name, raw, default) if isinstance(raw, str) and not isinstance(default, str) else raw
        if name in shared_names:
            shared[name] = tuple(value) if isinstance(default, tuple) else value
        else:
            pattern[name] = value
    try:
        params = base.replace(shared)
    except TypeError as exc:
        raise DepthfixError(f"bad parameter: {exc}") from None
    return params, pattern


def _split_pair(pair: str) -> tuple[str, str]:
    if "=" not in pair:
        raise DepthfixError(f"--set {pair!r} must look like name=value", hint="e.g. --set marker_size=30")
    k, v = pair.split("=", 1)
    return k.strip(), v.strip()
