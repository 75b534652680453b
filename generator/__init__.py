"""depthfix.generator: fixture definitions to complete fabrication bundles.

A definition is a script (``.py``), a data-only TOML spec (``.toml``) or a
mesh (``.stl``, ``.obj``, ``.3mf``); all are loaded by :func:`load_definition`
and built, checked and written by the same pipeline.

>>> from depthfix.generator import build_bundle
>>> build_bundle("vertical-cylinders", "out/")  # doctest: +SKIP
>>> build_bundle("fixtures/examples/fruit.toml", "out/")  # doctest: +SKIP
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from depthfix.lazy import lazy_exports

if TYPE_CHECKING:
    from depthfix.generator.build import BuiltFixture, build_bundle, build_fixture, check_summary, write_bundle
    from depthfix.generator.definition import Definition, PatternContext, builtin_names, load_definition
    from depthfix.generator.features import KINDS, Feature, transform_feature
    from depthfix.generator.params import FixtureParams
    from depthfix.generator.scaffold import new_definition
    from depthfix.generator.spec import load_spec
    from depthfix.generator.variants import build_variants, parse_sweep, write_variants

__all__ = [
    "KINDS",
    "BuiltFixture",
    "Definition",
    "Feature",
    "FixtureParams",
    "PatternContext",
    "build_bundle",
    "build_fixture",
    "build_variants",
    "builtin_names",
    "check_summary",
    "load_definition",
    "load_spec",
    "new_definition",
    "parse_sweep",
    "transform_feature",
    "write_bundle",
    "write_variants",
]

__getattr__, __dir__ = lazy_exports(__name__, {
    "BuiltFixture": "depthfix.generator.build",
    "build_bundle": "depthfix.generator.build",
    "build_fixture": "depthfix.generator.build",
    "check_summary": "depthfix.generator.build",
    "write_bundle": "depthfix.generator.build",
    "Definition": "depthfix.generator.definition",
    "PatternContext": "depthfix.generator.definition",
    "builtin_names": "depthfix.generator.definition",
    "load_definition": "depthfix.generator.definition",
    "KINDS": "depthfix.generator.features",
    "Feature": "depthfix.generator.features",
    "transform_feature": "depthfix.generator.features",
    "FixtureParams": "depthfix.generator.params",
    "new_definition": "depthfix.generator.scaffold",
    "load_spec": "depthfix.generator.spec",
    "build_variants": "depthfix.generator.variants",
    "parse_sweep": "depthfix.generator.variants",
    "write_variants": "depthfix.generator.variants",
})
