"""depthfix.generator: fixture definitions to complete fabrication bundles.

>>> from depthfix.generator import build_bundle
>>> build_bundle("vertical-cylinders", "out/")  # doctest: +SKIP
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from depthfix.lazy import lazy_exports

if TYPE_CHECKING:
    from depthfix.generator.build import BuiltFixture, build_bundle, build_fixture, write_bundle
    from depthfix.generator.definition import Definition, PatternContext, builtin_names, load_definition
    from depthfix.generator.features import KINDS, Feature, transform_feature
    from depthfix.generator.params import FixtureParams

__all__ = [
    "KINDS",
    "BuiltFixture",
    "Definition",
    "Feature",
    "FixtureParams",
    "PatternContext",
    "build_bundle",
    "build_fixture",
    "builtin_names",
    "load_definition",
    "transform_feature",
    "write_bundle",
]

__getattr__, __dir__ = lazy_exports(__name__, {
    "BuiltFixture": "depthfix.generator.build",
    "build_bundle": "depthfix.generator.build",
    "build_fixture": "depthfix.generator.build",
    "write_bundle": "depthfix.generator.build",
    "Definition": "depthfix.generator.definition",
    "PatternContext": "depthfix.generator.definition",
    "builtin_names": "depthfix.generator.definition",
    "load_definition": "depthfix.generator.definition",
    "KINDS": "depthfix.generator.features",
    "Feature": "depthfix.generator.features",
    "transform_feature": "depthfix.generator.features",
    "FixtureParams": "depthfix.generator.params",
})
