"""Time ``render_preview`` on a built-in reference mesh subdivided to >= 200k triangles.

Prints the median of several renders at the default 1200 x 800 px, both with a
fresh mesh object (Embree BVH built inside the call, as in a bundle build) and
with the BVH already built.

Run: .venv/bin/python benchmarks/preview.py [--runs 5] [--faces 200000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import describe_machine

from depthfix.aruco import marker_cells
from depthfix.generator import build_fixture
from depthfix.generator.preview import part_colors_for, render_preview


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--faces", type=int, default=200_000)
    args = parser.parse_args()
    built = build_fixture("vertical-cylinders")
    mesh, labels = built.reference_mesh()
    vertices, faces = mesh.vertices, mesh.faces
    while len(faces) < args.faces:  # each subdivision splits a triangle into four
        vertices, faces = trimesh.remesh.subdivide(vertices, faces)
        labels = np.repeat(labels, 4)
    p = built.params
    quads = [(np.asarray(c), marker_cells(p.marker_dictionary, i))
             for i, c in zip(p.marker_ids, p.marker_corners_mm(), strict=True)]
    colors = part_colors_for(built.labels)
    print(describe_machine())
    print(f"render_preview, 1200 x 800 px, {len(faces)} triangles, median of {args.runs} runs")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "preview.png"
        cold, warm = [], []
        for _ in range(args.runs):
            fresh = trimesh.Trimesh(vertices, faces, process=False)
            t0 = time.perf_counter()
            render_preview(fresh, labels, colors, quads, out)
            cold.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            render_preview(fresh, labels, colors, quads, out)
            warm.append(time.perf_counter() - t0)
    print(f"  including the BVH build {statistics.median(cold):6.2f} s   (aim: < 1.5 s)")
    print(f"  BVH already built       {statistics.median(warm):6.2f} s")


if __name__ == "__main__":
    main()
