"""depthfix.generator: fixture definitions to complete fabrication bundles.

>>> from depthfix.generator import build_bundle
>>> build_bundle("vertical-cylinders", "out/")  # doctest: +SKIP
"""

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
