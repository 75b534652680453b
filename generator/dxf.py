"""The backplate as a DXF drawing for laser cutters.

Layer ``CUT`` holds what the laser cuts through (outline, window, screw holes),
offset by half the kerf so that the parts come out at nominal size. Layer
``ETCH`` holds the four marker squares, exactly where the stickers' black
squares go (never kerf-offset: the etch is a line, not a cut edge).

The file is deterministic: the same layout gives the same bytes. ezdxf's
creation/update dates and GUIDs are pinned with its
``write_fixed_meta_data_for_testing`` option (dates 2000-01-01, GUIDs all
zero) for the duration of the write, and the CLASSES section is written in a
fixed order (ezdxf's own follows the hash seed).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import ezdxf
from ezdxf import bbox, units
from ezdxf.document import Drawing

from depthfix.generator.layout import BackplateLayout, rounded_rect_outline

__all__ = [
    "CUT_COLOR_ACI",
    "CUT_LAYER",
    "DXF_VERSION",
    "ETCH_COLOR_ACI",
    "ETCH_LAYER",
    "write_backplate_dxf",
]

DXF_VERSION = "R2010"
"""AutoCAD release of the written file (AC1024); every current laser package reads it."""

CUT_LAYER = "CUT"
"""Layer of the through-cuts: outline, window, screw holes."""

ETCH_LAYER = "ETCH"
"""Layer of the marker squares etched on the front face."""

CUT_COLOR_ACI = 1
"""AutoCAD Color Index of the cut layer (1 = red)."""

ETCH_COLOR_ACI = 5
"""AutoCAD Color Index of the etch layer (5 = blue)."""

MEASUREMENT_METRIC = 1
"""``$MEASUREMENT`` value for metric drawings."""

EXTENT_DECIMALS = 9
"""Decimals of ``$EXTMIN`` / ``$EXTMAX``, mm (the bounding box's floating-point noise is far below)."""


@contextlib.contextmanager
def _fixed_metadata() -> Iterator[None]:
    """Pin ezdxf's timestamps and GUIDs while the block runs, then restore the option."""
    previous = ezdxf.options.write_fixed_meta_data_for_testing
    ezdxf.options.write_fixed_meta_data_for_testing = True
    try:
        yield
    finally:
        ezdxf.options.write_fixed_meta_data_for_testing = previous


def _classes_in_a_fixed_order(doc: Drawing) -> None:
    """Add the CLASSES section's entries before ezdxf does, in an order that does not depend on the hash seed.

    When it saves, ezdxf adds a CLASS for every entity type in use by iterating a ``set`` of type
    names, so two processes with different ``PYTHONHASHSEED`` wrote ``LAYOUT`` and ``ACDBPLACEHOLDER``
    in either order. Entries already present keep their place, so adding the required ones and then
    the types in use, sorted, fixes the bytes.
    """
    from ezdxf.sections.classes import REQ_R2004, REQUIRED_CLASSES

    for name in REQUIRED_CLASSES.get(doc.dxfversion, REQ_R2004):
        doc.classes.add_class(name)
    for dxftype in sorted(doc.entitydb.dxf_types_in_use()):
        doc.classes.add_class(dxftype)


def write_backplate_dxf(layout: BackplateLayout, path: str | os.PathLike[str]) -> None:
    """Write the backplate's cut and etch drawing as DXF R2010, in mm.

    Parameters
    ----------
    layout : BackplateLayout
        The 2D backplate (fixture x-y plane, mm). Its ``kerf_mm`` sets the
        cut-path compensation: the outline grows by ``kerf_mm / 2`` on every
        side, the window and the screw holes shrink by the same amount.
    path : path-like
        Output file; it is overwritten.

    Notes
    -----
    Coordinates are the fixture frame's x and y in mm (origin at the plate
    centre, +y up), so the drawing is seen from the front, as the camera sees
    the plate. ``$INSUNITS`` = 4 (mm) and ``$MEASUREMENT`` = 1 (metric).

    - ``CUT`` (red): the outline as one closed LWPOLYLINE whose four corner
      arcs are exact bulge segments; the window as a closed LWPOLYLINE; each
      screw hole as a CIRCLE.
    - ``ETCH`` (blue): each marker's black square as a closed LWPOLYLINE with
      vertices in OpenCV corner order (the marker's own top-left, top-right,
      bottom-right, bottom-left).

    ``$EXTMIN`` / ``$EXTMAX`` hold the drawing's extents (the kerf-compensated
    outline), measured by ezdxf's bounding-box module, rounded to 1e-9 mm.

    Raises
    ------
    DepthfixError
        Before writing, for a kerf that would invert or swallow a cut
        (:meth:`~depthfix.generator.layout.BackplateLayout.kerf_problems`).
    """
    layout.check_kerf()
    with _fixed_metadata():
        doc = ezdxf.new(DXF_VERSION)
        doc.units = units.MM
        doc.header["$INSUNITS"] = units.MM
        doc.header["$MEASUREMENT"] = MEASUREMENT_METRIC
        doc.layers.add(CUT_LAYER, color=CUT_COLOR_ACI)
        doc.layers.add(ETCH_LAYER, color=ETCH_COLOR_ACI)
        msp = doc.modelspace()

        cut = {"layer": CUT_LAYER}
        msp.add_lwpolyline(rounded_rect_outline(*layout.outline_path()), format="xyb",
                           close=True, dxfattribs=cut)
        msp.add_lwpolyline([(float(x), float(y)) for x, y in layout.window_path()], format="xy",
                           close=True, dxfattribs=cut)
        radius_mm = layout.hole_path_radius_mm()
        for cx, cy in layout.hole_centers_mm:
            msp.add_circle((float(cx), float(cy)), radius_mm, dxfattribs=cut)

        for marker in layout.markers:
            msp.add_lwpolyline([(float(x), float(y)) for x, y in marker.corners_mm], format="xy",
                               close=True, dxfattribs={"layer": ETCH_LAYER})
        box = bbox.extents(msp)
        # ezdxf writes the modelspace layout's extents into $EXTMIN / $EXTMAX when it saves
        msp.reset_extents(tuple(round(float(v), EXTENT_DECIMALS) + 0.0 for v in box.extmin),
                          tuple(round(float(v), EXTENT_DECIMALS) + 0.0 for v in box.extmax))
        _classes_in_a_fixed_order(doc)
        doc.saveas(os.fspath(path))
