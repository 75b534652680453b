"""Printable marker stickers: vector ArUco markers at exact size, PDF and SVG.

Each sticker is the marker's black square (``size_mm`` including the border
cells), drawn as black vector rectangles from the dictionary bits (runs of
black cells in a row merged into one rectangle, all of a marker in one filled
path so renderers show no seams), inside a white quiet zone one cell wide.
A thin light-grey outline marks where to cut; black crop marks sit just
outside its corners. Above each sticker an arrow marks the marker's top edge
(row 0 of :func:`depthfix.aruco.marker_cells`), which goes toward +y on the
plate; below it the id and position ("ID 231 · top-left"). Each page also
carries a 100 mm scale bar along X and one along Y with 1 mm ticks, and the
note "Print at 100 % / actual size".

The four stickers sit in a 2 x 2 grid in the plate's arrangement. If they do
not fit one page, the PDF continues on more pages (each with scale bars and
note), while the SVG, which is one page by nature, refuses with a
:class:`DepthfixError` naming ``marker_size_mm``, the page and the largest
size that fits. :func:`write_sticker_sheets` checks this before writing
anything.

Both files are drawn from one list of page items (lengths in mm, page origin
top-left, y down), so they cannot disagree. In the SVG, each marker's black
squares are the group ``<g id="marker-<id>">`` with
``transform="translate(x y)"`` (also in ``data-origin-mm``) placing the
marker's own top-left corner on the sheet, and ``data-size-mm``,
``data-cells`` giving its size and its cells per side; the path inside is in
marker-local mm (x right, y down from the top-left corner).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from depthfix.aruco import marker_cells
from depthfix.errors import DepthfixError
from depthfix.generator.drawing import (
    BLACK,
    WHITE,
    Color,
    Item,
    Line,
    MarkerCells,
    Polygon,
    Rect,
    Text,
    text_width_mm,
    write_pdf_pages,
    write_svg_page,
)
from depthfix.generator.layout import BackplateLayout, MarkerPlacement

__all__ = [
    "PAGE_SIZES_MM",
    "QUIET_ZONE_CELLS",
    "SCALE_BAR_LENGTH_MM",
    "write_sticker_pdf",
    "write_sticker_sheets",
    "write_sticker_svg",
]

PAGE_SIZES_MM: dict[str, tuple[float, float]] = {"A4": (210.0, 297.0), "Letter": (215.9, 279.4)}
"""Supported pages, (width, height) in mm, portrait."""

QUIET_ZONE_CELLS = 1
"""Width of the white quiet zone around each black square, in marker cells."""

PAGE_MARGIN_MM = 12.0
"""Blank margin on every side of the page, mm (beyond any printer's unprintable border)."""

HEADER_HEIGHT_MM = 26.0
"""Height of the title and notes band at the top of each page, mm."""

BLOCK_GAP_MM = 6.0
"""Free space between neighbouring sticker blocks, mm."""

CROP_GAP_MM = 1.5
"""Gap between a sticker's corner and the start of its crop marks, mm."""

CROP_LENGTH_MM = 4.0
"""Length of each crop mark, mm."""

CROP_STROKE_MM = 0.1
"""Line width of the crop marks, mm."""

CUT_OUTLINE_STROKE_MM = 0.1
"""Line width of the light-grey cut outline at the quiet zone's outer edge, mm."""

ARROW_LENGTH_MM = 3.5
"""Length of the "this edge up" arrow above each sticker, mm."""

ARROW_HEAD_LENGTH_MM = 1.4
"""Length of the arrow's head, mm."""

ARROW_HEAD_WIDTH_MM = 1.6
"""Width of the arrow's head, mm."""

ARROW_STROKE_MM = 0.3
"""Line width of the arrow's shaft, mm."""

LABEL_FONT_MM = 3.0
"""Height of the "ID 231 · top-left" label, mm (about 8.5 pt)."""

LABEL_GAP_MM = 1.0
"""Space between the bottom crop marks and the top of the label, mm."""

TITLE_FONT_MM = 4.2
"""Height of the page title, mm."""

NOTE_FONT_MM = 3.2
"""Height of the notes under the title, mm."""

SMALL_FONT_MM = 2.5
"""Height of scale-bar numbers and the arrow's "UP", mm."""

LINE_SPACING = 1.45
"""Baseline-to-baseline distance as a multiple of the font height."""

SCALE_BAR_LENGTH_MM = 100.0
"""Length of each scale bar, mm."""

SCALE_BAR_STROKE_MM = 0.15
"""Line width of the scale bars' base lines, mm."""

TICK_STROKE_MM = 0.1
"""Line width of the scale-bar ticks, mm."""

TICK_MM = 1.5
"""Length of the 1 mm ticks, mm."""

TICK_MID_MM = 2.5
"""Length of the 5 mm ticks, mm."""

TICK_LONG_MM = 4.0
"""Length of the 10 mm ticks (the numbered ones), mm."""

TICK_STEP_MM = 1.0
"""Spacing of the finest ticks, mm."""

TICKS_PER_MID = 5
"""Every this many fine ticks is a 5 mm tick."""

TICKS_PER_LONG = 10
"""Every this many fine ticks is a numbered 10 mm tick."""

SCALE_NUMBER_GAP_MM = 1.0
"""Space between a scale bar's line and its numbers, mm."""

X_BAR_BAND_MM = 10.0
"""Height reserved for the X scale bar at the bottom of the page, mm."""

Y_BAR_LABEL_WIDTH_MM = 6.0
"""Width reserved for the Y scale bar's numbers, left of its line, mm."""

Y_BAR_BAND_MM = 14.0
"""Width reserved for the Y scale bar at the left of the page, mm."""

CUT_GREY: Color = (179, 179, 179)
"""Colour of the cut outline (8-bit RGB): light grey, visible but not mistaken for the marker."""

MAX_SEARCH_SIZE_MM = 1000.0
"""Upper bound of the search for the largest marker that fits a page, mm."""

SIZE_SEARCH_STEPS = 40
"""Bisection steps of that search (resolution far below 0.1 mm)."""

PRINT_NOTE = "Print at 100 % / actual size \u2014 do not scale to fit; check the 100 mm bars."
"""The printing instruction on every page."""

SVG_TITLE = "depthfix marker stickers; 1 unit = 1 mm; print at 100 %"
"""Title of the sticker SVG."""

@dataclass(frozen=True)
class _Grid:
    """How sticker blocks tile a page (all lengths mm)."""

    block_w: float
    block_h: float
    columns: int
    rows: int
    origin_x: float
    origin_y: float

    @property
    def per_page(self) -> int:
        return self.columns * self.rows


# --------------------------------------------------------------------- layout
def _page_size(page: str) -> tuple[float, float]:
    if page not in PAGE_SIZES_MM:
        raise DepthfixError(f"unknown sticker page {page!r}",
                            hint="use one of: " + ", ".join(PAGE_SIZES_MM))
    return PAGE_SIZES_MM[page]


def _label(marker: MarkerPlacement) -> str:
    return f"ID {marker.id} \u00b7 {marker.position}"


def _sticker_side_mm(size_mm: float, cells: int) -> float:
    """Side of a sticker (black square plus quiet zone on both sides), mm."""
    return size_mm * (1 + 2 * QUIET_ZONE_CELLS / cells)


def _grid(page: str, size_mm: float, cells: int, label_width_mm: float) -> _Grid:
    """Tile the page's free area with sticker blocks of markers ``size_mm`` wide."""
    page_w, page_h = _page_size(page)
    side = _sticker_side_mm(size_mm, cells)
    crop = CROP_GAP_MM + CROP_LENGTH_MM
    block_w = max(side + 2 * crop, label_width_mm)
    block_h = crop + side + crop + LABEL_GAP_MM + LABEL_FONT_MM * LINE_SPACING
    area_x0 = PAGE_MARGIN_MM + Y_BAR_BAND_MM
    area_y0 = PAGE_MARGIN_MM + HEADER_HEIGHT_MM
    area_w = page_w - PAGE_MARGIN_MM - area_x0
    area_h = page_h - PAGE_MARGIN_MM - X_BAR_BAND_MM - area_y0
    columns = min(2, max(0, math.floor((area_w + BLOCK_GAP_MM) / (block_w + BLOCK_GAP_MM))))
    rows = max(0, math.floor((area_h + BLOCK_GAP_MM) / (block_h + BLOCK_GAP_MM)))
    used_w = columns * block_w + max(columns - 1, 0) * BLOCK_GAP_MM
    return _Grid(block_w=block_w, block_h=block_h, columns=columns, rows=rows,
                 origin_x=area_x0 + (area_w - used_w) / 2, origin_y=area_y0)


def _largest_size_mm(page: str, cells: int, label_width_mm: float, per_page: int) -> float:
    """Largest marker size (mm) of which ``per_page`` stickers fit one page."""
    lo, hi = 0.0, MAX_SEARCH_SIZE_MM
    for _ in range(SIZE_SEARCH_STEPS):
        mid = (lo + hi) / 2
        if _grid(page, mid, cells, label_width_mm).per_page >= per_page:
            lo = mid
        else:
            hi = mid
    return lo


def _too_large(page: str, size_mm: float, cells: int, label_width_mm: float, need: int,
               what: str) -> DepthfixError:
    largest = _largest_size_mm(page, cells, label_width_mm, need)
    return DepthfixError(
        f"marker_size_mm = {size_mm:g} is too large: {what} on a {page} page "
        f"(at most {math.floor(largest * 10) / 10:g} mm fits)",
        hint="choose a smaller marker_size_mm, or print the PDF, which continues on more pages",
    )


def _sticker_items(marker: MarkerPlacement, cells: np.ndarray, x: float, y: float,
                   block_w: float) -> list[Item]:
    """Everything of one sticker block whose top-left is (x, y), page mm."""
    n = cells.shape[0]
    quiet = QUIET_ZONE_CELLS * marker.size_mm / n
    side = marker.size_mm + 2 * quiet
    crop = CROP_GAP_MM + CROP_LENGTH_MM
    sx, sy = x + (block_w - side) / 2, y + crop  # sticker's top-left
    cx = sx + side / 2
    items: list[Item] = [
        Rect(sx, sy, side, side, fill=WHITE, stroke=CUT_GREY, stroke_mm=CUT_OUTLINE_STROKE_MM,
              element_id=f"sticker-{marker.id}"),
        MarkerCells(marker.id, marker.position, sx + quiet, sy + quiet, marker.size_mm, cells),
    ]
    for px in (sx, sx + side):
        for py, out in ((sy, -1.0), (sy + side, 1.0)):
            # vertical mark continuing the sticker's side edge, outward in y
            items.append(Line(px, py + out * CROP_GAP_MM, px, py + out * crop,
                               CROP_STROKE_MM, BLACK))
    for py in (sy, sy + side):
        for px, out in ((sx, -1.0), (sx + side, 1.0)):
            # horizontal mark continuing the top or bottom edge, outward in x
            items.append(Line(px + out * CROP_GAP_MM, py, px + out * crop, py,
                               CROP_STROKE_MM, BLACK))
    tip_y = sy - CROP_GAP_MM - ARROW_LENGTH_MM
    head_base_y = tip_y + ARROW_HEAD_LENGTH_MM
    items.append(Line(cx, sy - CROP_GAP_MM, cx, head_base_y, ARROW_STROKE_MM, BLACK))
    items.append(Polygon(((cx, tip_y), (cx + ARROW_HEAD_WIDTH_MM / 2, head_base_y),
                           (cx - ARROW_HEAD_WIDTH_MM / 2, head_base_y)), BLACK))
    items.append(Text(cx + ARROW_HEAD_WIDTH_MM, sy - CROP_GAP_MM, "UP", SMALL_FONT_MM, "start"))
    label_y = sy + side + crop + LABEL_GAP_MM + LABEL_FONT_MM
    items.append(Text(cx, label_y, _label(marker), LABEL_FONT_MM, "middle"))
    return items


def _scale_bar_items(page_w: float, page_h: float) -> list[Item]:
    """Draw the 100 mm X bar along the bottom and the 100 mm Y bar along the left, page mm."""
    items: list[Item] = []
    n_ticks = round(SCALE_BAR_LENGTH_MM / TICK_STEP_MM)

    def tick_length(i: int) -> float:
        if i % TICKS_PER_LONG == 0:
            return TICK_LONG_MM
        return TICK_MID_MM if i % TICKS_PER_MID == 0 else TICK_MM

    # X bar: base line at the bottom, ticks rising from it, numbers below.
    x0 = PAGE_MARGIN_MM + Y_BAR_BAND_MM
    y_line = page_h - PAGE_MARGIN_MM - X_BAR_BAND_MM + TICK_LONG_MM
    items.append(Line(x0, y_line, x0 + SCALE_BAR_LENGTH_MM, y_line, SCALE_BAR_STROKE_MM, BLACK))
    for i in range(n_ticks + 1):
        x = x0 + i * TICK_STEP_MM
        items.append(Line(x, y_line, x, y_line - tick_length(i), TICK_STROKE_MM, BLACK))
        if i % TICKS_PER_LONG == 0:
            items.append(Text(x, y_line + SCALE_NUMBER_GAP_MM + SMALL_FONT_MM,
                               f"{i * TICK_STEP_MM:g}", SMALL_FONT_MM, "middle"))
    items.append(Text(x0 + SCALE_BAR_LENGTH_MM + TICK_LONG_MM, y_line,
                       f"X: {SCALE_BAR_LENGTH_MM:g} mm", NOTE_FONT_MM, "start"))

    # Y bar: base line at the left, ticks to the right, numbers to the left.
    x_line = PAGE_MARGIN_MM + Y_BAR_LABEL_WIDTH_MM
    y0 = PAGE_MARGIN_MM + HEADER_HEIGHT_MM
    items.append(Line(x_line, y0, x_line, y0 + SCALE_BAR_LENGTH_MM, SCALE_BAR_STROKE_MM, BLACK))
    for i in range(n_ticks + 1):
        y = y0 + i * TICK_STEP_MM
        items.append(Line(x_line, y, x_line + tick_length(i), y, TICK_STROKE_MM, BLACK))
        if i % TICKS_PER_LONG == 0:
            items.append(Text(x_line - SCALE_NUMBER_GAP_MM, y + SMALL_FONT_MM / 2,
                               f"{i * TICK_STEP_MM:g}", SMALL_FONT_MM, "end"))
    items.append(Text(x_line, y0 + SCALE_BAR_LENGTH_MM + TICK_LONG_MM + NOTE_FONT_MM,
                       f"Y: {SCALE_BAR_LENGTH_MM:g} mm", NOTE_FONT_MM, "start"))
    return items


def _header_items(page_w: float, dictionary: str, sizes: str, page_no: int,
                  pages: int) -> list[Item]:
    y = PAGE_MARGIN_MM + TITLE_FONT_MM
    items: list[Item] = [
        Text(PAGE_MARGIN_MM, y, f"depthfix marker stickers \u00b7 {dictionary} \u00b7 "
              f"black square {sizes} mm", TITLE_FONT_MM, "start"),
        Text(page_w - PAGE_MARGIN_MM, y, f"page {page_no} of {pages}", NOTE_FONT_MM, "end"),
    ]
    y += TITLE_FONT_MM * LINE_SPACING
    items.append(Text(PAGE_MARGIN_MM, y, PRINT_NOTE, NOTE_FONT_MM, "start"))
    y += NOTE_FONT_MM * LINE_SPACING
    items.append(Text(PAGE_MARGIN_MM, y, "Cut on the grey outline (crop marks at its corners). "
                       "Stick the black square exactly into", NOTE_FONT_MM, "start"))
    y += NOTE_FONT_MM * LINE_SPACING
    items.append(Text(PAGE_MARGIN_MM, y, "the etched square named by its label, the arrow "
                       "toward the plate's top edge.", NOTE_FONT_MM, "start"))
    return items


def _pages(layout: BackplateLayout, dictionary: str, page: str) -> list[list[Item]]:
    """Lay the four stickers out on as many pages as needed."""
    page_w, page_h = _page_size(page)
    cells = [marker_cells(dictionary, m.id) for m in layout.markers]
    n_cells = cells[0].shape[0]
    size_mm = max(m.size_mm for m in layout.markers)
    label_w = max(text_width_mm(_label(m), LABEL_FONT_MM) for m in layout.markers)
    grid = _grid(page, size_mm, n_cells, label_w)
    if grid.per_page == 0:
        raise _too_large(page, size_mm, n_cells, label_w, 1, "not even one sticker fits")
    n_pages = math.ceil(len(layout.markers) / grid.per_page)
    sizes = "/".join(dict.fromkeys(f"{m.size_mm:g}" for m in layout.markers))
    pages: list[list[Item]] = []
    for p in range(n_pages):
        items: list[Item] = [Rect(0.0, 0.0, page_w, page_h, fill=WHITE, stroke=None,
                                    stroke_mm=0.0, element_id="page-background")]
        items += _header_items(page_w, dictionary, sizes, p + 1, n_pages)
        items += _scale_bar_items(page_w, page_h)
        chunk = range(p * grid.per_page, min((p + 1) * grid.per_page, len(layout.markers)))
        for slot, i in enumerate(chunk):
            row, col = divmod(slot, grid.columns)
            x = grid.origin_x + col * (grid.block_w + BLOCK_GAP_MM)
            y = grid.origin_y + row * (grid.block_h + BLOCK_GAP_MM)
            items += _sticker_items(layout.markers[i], cells[i], x, y, grid.block_w)
        pages.append(items)
    return pages


def _check_one_page(layout: BackplateLayout, dictionary: str, page: str,
                    pages: list[list[Item]]) -> None:
    if len(pages) > 1:
        cells = marker_cells(dictionary, layout.markers[0].id).shape[0]
        size_mm = max(m.size_mm for m in layout.markers)
        label_w = max(text_width_mm(_label(m), LABEL_FONT_MM) for m in layout.markers)
        raise _too_large(page, size_mm, cells, label_w, len(layout.markers),
                         f"the {len(layout.markers)} stickers need {len(pages)} pages and "
                         "stickers.svg is one page")


def _write_svg(items: list[Item], page: str, path: str | os.PathLike[str]) -> None:
    write_svg_page(items, _page_size(page), SVG_TITLE, path)


def _write_pdf(pages: list[list[Item]], page: str, dictionary: str,
               path: str | os.PathLike[str]) -> None:
    info = {"title": f"depthfix marker stickers ({dictionary})", "author": "depthfix",
            "creator": "depthfix.generator.stickers", "subject": PRINT_NOTE}
    write_pdf_pages(pages, _page_size(page), info, path)


# --------------------------------------------------------------------- public
def write_sticker_pdf(layout: BackplateLayout, dictionary: str, path: str | os.PathLike[str],
                      page: str = "A4") -> None:
    """Write the sticker sheet as a vector PDF, on as many pages as needed.

    Parameters
    ----------
    layout : BackplateLayout
        The backplate; its four markers (ids, positions, ``size_mm``) are drawn.
    dictionary : str
        OpenCV dictionary name, e.g. ``"DICT_4X4_1000"``.
    path : path-like
        Output file; it is overwritten.
    page : {"A4", "Letter"}
        Paper size (portrait).

    Raises
    ------
    DepthfixError
        For an unknown page or dictionary, an id not in the dictionary, or a
        marker too large for even one sticker per page.

    Notes
    -----
    Written with reportlab in ``invariant`` mode (no dates, fixed document
    id), so the same input gives the same bytes. Lengths are converted to
    points with :data:`POINTS_PER_MM`.
    """
    _write_pdf(_pages(layout, dictionary, page), page, dictionary, path)


def write_sticker_svg(layout: BackplateLayout, dictionary: str, path: str | os.PathLike[str],
                      page: str = "A4") -> None:
    """Write the sticker sheet as one true-size SVG page (mm).

    Parameters
    ----------
    layout, dictionary, page
        As for :func:`write_sticker_pdf`.
    path : path-like
        Output file; it is overwritten.

    Raises
    ------
    DepthfixError
        As for :func:`write_sticker_pdf`, and when the four stickers do not
        fit one page (the message names ``marker_size_mm``, the page and the
        largest size that fits).
    """
    pages = _pages(layout, dictionary, page)
    _check_one_page(layout, dictionary, page, pages)
    _write_svg(pages[0], page, path)


def write_sticker_sheets(layout: BackplateLayout, dictionary: str,
                         pdf_path: str | os.PathLike[str], svg_path: str | os.PathLike[str],
                         page: str = "A4") -> None:
    """Write ``stickers.pdf`` and ``stickers.svg`` from one page layout.

    Parameters
    ----------
    layout : BackplateLayout
        The backplate; its four markers are drawn, each black square exactly
        ``marker.size_mm`` wide (cell = size / (k + 2)).
    dictionary : str
        OpenCV dictionary name, e.g. ``"DICT_4X4_1000"``.
    pdf_path, svg_path : path-like
        Output files; they are overwritten.
    page : {"A4", "Letter"}
        Paper size (portrait).

    Raises
    ------
    DepthfixError
        Before anything is written: for an unknown page or dictionary, an id
        not in the dictionary, or markers too large for the four stickers to
        fit one page (the SVG is a single page).
    """
    pages = _pages(layout, dictionary, page)
    _check_one_page(layout, dictionary, page, pages)
    _write_svg(pages[0], page, svg_path)
    _write_pdf(pages, page, dictionary, pdf_path)
