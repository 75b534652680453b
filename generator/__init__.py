"""depthfix.generator: fixture definitions to complete fabrication bundles.

A definition is a script (``.py``), a data-only TOML spec (``.toml``) or a
mesh (``.stl``, ``.obj``, ``.3mf``); all are loaded by :func:`load_definition`
and built, checked and written by the same pipeline.

>>> from depthfix.generator import build_bundle, builtin_names
>>> builtin_names()
['angled-plates', 'horizontal-cylinders', 'siemens-star', 'spheres', 'vertical-cylinders']
>>> path = build_bundle("vertical-cylinders", "out")
>>> sorted(p.name for p in path.iterdir())[:4]
['.depthfix.json', 'BUILD.md', 'backplate-preview.png', 'backplate.dxf']
"""

from __future__ import annotations

from depthfix.lazy import attach_package

__getattr__, __dir__, __all__ = attach_package(__name__, __file__, "depthfix.generator")
