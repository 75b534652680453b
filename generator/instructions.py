"""``BUILD.md``: how a print shop turns a bundle into parts.

Written from the same metadata as ``fixture.json``, so every number in the
instructions is the number the evaluator measures against.
"""

from __future__ import annotations

from typing import Any

__all__ = ["build_instructions"]

# An M3 screw must pass both plates and take a nut (about 2.4 mm) with a thread to spare, mm.
_NUT_AND_SPARE_MM = 3.0
_STANDARD_SCREW_LENGTHS_MM = (8, 10, 12, 16, 20, 25, 30)


def _screw_length(total_mm: float) -> int:
    need = total_mm + _NUT_AND_SPARE_MM
    return next((n for n in _STANDARD_SCREW_LENGTHS_MM if n >= need), int(need + 1))


def _value(v: object) -> str:
    """A parameter for the feature table: numbers with :g, vectors as (x, y, z)."""
    if isinstance(v, list):
        return "(" + ", ".join(_value(x) for x in v) + ")"
    return f"{v:g}" if isinstance(v, float) else str(v)


def build_instructions(meta: dict[str, Any]) -> str:
    """The Markdown text of ``BUILD.md`` for a bundle's metadata (``fixture.json`` contents)."""
    p = meta["parameters"]
    pr = meta["print"]
    thickness = p["plate_thickness_mm"] + p["pattern_plate_thickness_mm"]
    screw = _screw_length(thickness)
    markers = "\n".join(
        f"| {m['id']} | {m['position']} | ({m['center_mm'][0]:g}, {m['center_mm'][1]:g}) | {m['size_mm']:g} |"
        for m in meta["markers"])
    features = "\n".join(f"| `{f['label']}` | {f['kind']} | "
                         + ", ".join(f"{k} = {_value(v)}" for k, v in f["params"].items())
                         + " |" for f in meta["features"])
    angle = pr.get("max_overhang_deg", 45.0)
    if pr["supports_needed"]:
        supports = (f"Supports are needed: {pr['overhang_area_mm2']:g} mm² of the body overhangs more than "
                    f"{angle:g}°. Use soluble support (PVA/BVOH on a dual-extruder printer, as the published "
                    f"fixtures were made) or a breakaway support that leaves no marks on the pattern's front; "
                    f"a scarred surface is measured as camera error.")
    else:
        supports = f"No supports are needed: nothing overhangs more than {angle:g}°."
    kerf = p["kerf_mm"]
    kerf_text = (f"The cut paths are already offset by half the kerf ({kerf:g} mm): cut on the lines."
                 if kerf else "The cut paths are nominal (kerf 0). If your laser's kerf matters at this scale, "
                 "regenerate with `--set kerf_mm=<your kerf>` and the paths are offset by half of it.")
    return f"""# Building the `{meta['name']}` fixture

{meta['description']}.

Everything here comes from the same geometry as `fixture.json` and `reference.ply`;
measure the finished parts against the numbers below.

## Parts and files

| part | file | how |
|---|---|---|
| Backplate | `backplate.dxf` (or `backplate.svg`) | laser cut |
| Pattern plate with test pattern | `pattern.3mf` (or `pattern.stl`) | 3D print, one piece |
| Marker stickers | `stickers.pdf` (or `stickers.svg`) | paper or vinyl sticker sheet |
| All parts for CAD | `fixture.step` | reference only |

## 1. Laser-cut the backplate

- Material: flat sheet {p['plate_thickness_mm']:g} mm thick (the published fixture used 1/4 in birch
  plywood). Any flat, matte material works; the thickness must match, because the evaluator puts the
  stickers at z = {meta['front_z_mm']:g} mm.
- Outline {p['plate_width_mm']:g} × {p['plate_height_mm']:g} mm with {p['plate_corner_radius_mm']:g} mm
  corners, a {p['window_width_mm']:g} × {p['window_height_mm']:g} mm window, and four
  Ø {p['hole_diameter_mm']:g} mm holes at (±{p['hole_offset_x_mm']:g}, ±{p['hole_offset_y_mm']:g}) mm.
- Layer `CUT` (red in the SVG) is cut through. Layer `ETCH` (blue) is engraved lightly: the four
  marker squares, {p['marker_size_mm']:g} mm each.
- {kerf_text}
- Units are millimetres (`$INSUNITS` = 4). Import at 100 %; check the outline measures
  {p['plate_width_mm']:g} mm across.

## 2. Print the pattern

- Print `pattern.3mf` as it is placed: flat, the plate parallel to the bed. The body is
  {pr['height_mm']:g} mm tall and {pr['volume_mm3'] / 1000:.1f} cm³.
- {supports}
- Layer height 0.1–0.2 mm, 100 % infill for the thin features, matte filament in a light
  colour (shiny or dark filament changes what the camera sees).
- The plate is {p['pattern_plate_width_mm']:g} × {p['pattern_plate_height_mm']:g} ×
  {p['pattern_plate_thickness_mm']:g} mm with matching Ø {p['hole_diameter_mm']:g} mm holes.

The pattern's features (the evaluator reports metrics for each):

| label | kind | parameters |
|---|---|---|
{features}

## 3. Print and place the markers

- Print `stickers.pdf` at **100 % / actual size** (turn off "fit to page"). Measure both 100 mm
  scale bars with calipers; each must be 100.0 ± 0.3 mm, or the markers are the wrong size.
- Dictionary `{meta['dictionary']}`. Cut each sticker on its cut marks, keeping the white quiet zone.
- Stick each marker inside its etched square with the arrow pointing up (toward +y, the plate's top):

| id | position | centre (x, y) mm | size mm |
|---|---|---|---|
{markers}

- The black square must fill the etched square exactly; a sticker 0.5 mm off moves the registration.
  The stickers must lie flat: no bubbles, no curled corners.

## 4. Assemble

- Screw the pattern plate onto the front of the backplate (the side with the stickers) with four
  M3 × {screw} mm screws and nuts; the two plates are {thickness:g} mm together.
- The window of both plates must line up; the pattern's top is the plate's +y side.

## 5. Check before measuring

- Backplate outline {p['plate_width_mm']:g} × {p['plate_height_mm']:g} mm, window
  {p['window_width_mm']:g} mm, marker squares {p['marker_size_mm']:g} mm.
- Run `depthfix detect IMAGE --fixture <this folder> --intrinsics camera.json` on a first frame:
  it must find all four markers and reproject them below 1 px.
"""
