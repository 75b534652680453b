"""Type stub and the single declaration of the lazily exported names (see depthfix.lazy)."""

from .build import BuiltFixture as BuiltFixture
from .build import build_bundle as build_bundle
from .build import build_fixture as build_fixture
from .build import check_summary as check_summary
from .build import write_bundle as write_bundle
from .definition import builtin_names as builtin_names
from .definition import load_definition as load_definition
from .definitiontype import Definition as Definition
from .definitiontype import PatternContext as PatternContext
from .features import KINDS as KINDS
from .features import Feature as Feature
from .features import transform_feature as transform_feature
from .params import FixtureParams as FixtureParams
from .scaffold import new_definition as new_definition
from .spec import load_spec as load_spec
from .variants import build_variants as build_variants
from .variants import parse_sweep as parse_sweep
from .variants import write_variants as write_variants
