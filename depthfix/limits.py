"""Resource limits: how large an input may be before depthfix refuses it.

Limits keep a hostile or mistaken input from exhausting the machine: each is
checked from a file's header or a definition's declared counts *before* the
work or the memory is spent. They are not tolerances (which decide whether a
measurement passes); see :mod:`depthfix.tolerances` for those.

>>> DEFAULT_LIMITS.max_image_pixels
50000000
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT_LIMITS", "Limits"]


@dataclass(frozen=True)
class Limits:
    """Largest inputs accepted.

    Attributes
    ----------
    max_definition_bytes : int
        Largest TOML pattern spec accepted, bytes; a bigger file is refused
        before it is parsed.
    max_pattern_features : int
        Most features a pattern may have (TOML spec or mesh components), count;
        more is refused before any geometry is made.
    max_mesh_triangles : int
        Most triangles an input mesh pattern (or scanned reference) may have,
        count; checked from the file's header before it is loaded.
    max_thickness_samples : int
        Most surface samples used when measuring a mesh feature's thickness by
        casting rays inward along the normals, count.
    max_sweep_values : int
        Most bundles one ``--sweep`` may produce, count.
    max_image_pixels : int
        Largest image decoded (colour or depth), pixels; checked from the PNG
        or JPEG header. 50 Mpx is above every depth camera's colour stream.
    max_image_file_bytes : int
        Largest image file read, bytes.
    max_camera_pixels : int
        Largest simulated or live camera image, pixels. Rendering costs about
        2 kB per pixel, so 16.8 Mpx (4096 x 4096) stays within a few GB.
    max_ply_vertices : int
        Most vertices of a point-cloud or mesh PLY read, count; checked from
        the header before the data is read.
    max_frames : int
        Most frames of one sequence capture, count.
    max_sequence_bytes : int
        Most memory a whole-sequence evaluation keeps for its temporal
        statistics and median frame (each frame's raw 16-bit depth and
        colour inside the fixture's image rectangle, 5 bytes a pixel: 0.30 MB
        per frame for a D415 at 610 mm), bytes; a longer sequence is refused
        with a hint.
    """

    max_definition_bytes: int = 1_000_000
    max_pattern_features: int = 256
    max_mesh_triangles: int = 2_000_000
    max_thickness_samples: int = 20_000
    max_sweep_values: int = 100
    max_image_pixels: int = 50_000_000
    max_image_file_bytes: int = 500_000_000
    max_camera_pixels: int = 4096 * 4096
    max_ply_vertices: int = 50_000_000
    max_frames: int = 100_000
    max_sequence_bytes: int = 4_000_000_000


DEFAULT_LIMITS = Limits()
