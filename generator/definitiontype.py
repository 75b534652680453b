"""The definition types: what a fixture definition is, whichever file it comes from.

:class:`Definition` and :class:`PatternContext` live here, below the readers that
make them (:mod:`depthfix.generator.definition` for scripts and built-ins,
:mod:`depthfix.generator.spec` for TOML specs, :mod:`depthfix.generator.meshpattern`
for mesh files), so that the dispatcher imports the readers and no reader imports
the dispatcher.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthfix.errors import DepthfixError
from depthfix.generator.features import Feature
from depthfix.generator.params import FixtureParams, Range

__all__ = ["Definition", "PatternContext"]


@dataclass(frozen=True)
class PatternContext:
    """What a definition's ``build`` receives.

    Attributes
    ----------
    fixture : FixtureParams
        The shared parameters after overrides.
    params : dict
        The pattern's parameters after overrides.
    """

    fixture: FixtureParams
    params: dict[str, Any]

    @property
    def front_z_mm(self) -> float:
        """Z of the backplate's front face (= back of the pattern plate), mm."""
        return self.fixture.front_z_mm

    @property
    def window_half_mm(self) -> tuple[float, float]:
        """Half the window's width and height, mm."""
        return self.fixture.window_half_mm


@dataclass(frozen=True)
class Definition:
    """A loaded fixture definition.

    Attributes
    ----------
    name : str
        Bundle name (file stem with ``_`` as ``-``).
    description : str
        One line.
    path : Path
        The script.
    parameters : dict
        Pattern parameters and their defaults.
    fixture_defaults : dict
        Changes to the shared defaults.
    build : callable
        ``build(ctx) -> list[Feature]``.
    sources : tuple of Path
        Further files the definition reads (a TOML spec's mesh).
    format : str
        ``"script"``, ``"toml"`` or ``"mesh"``.
    bounds : dict
        ``{parameter: Range}``: the definition's own ranges of its parameters.
    """

    name: str
    description: str
    path: Path
    parameters: dict[str, Any]
    fixture_defaults: dict[str, Any]
    build: Callable[[PatternContext], list[Feature]] = field(repr=False)
    sources: tuple[Path, ...] = ()
    format: str = "script"
    bounds: dict[str, Range] = field(default_factory=dict)

    def make_features(self, ctx: PatternContext) -> list[Feature]:
        """Run ``build(ctx)`` and check that it returned a list of :class:`Feature`.

        Raises
        ------
        DepthfixError
            Naming the definition, for anything raised inside ``build`` (the
            exception's type and text), a ``sys.exit`` from it, or a result
            that is not a list or tuple of Feature.
        """
        where = f"{self.path.name}: build()"
        try:
            out = self.build(ctx)
        except DepthfixError:
            raise
        except SystemExit as exc:
            raise DepthfixError(f"{where} called sys.exit({exc.code!r}) instead of returning its features",
                                hint="a definition returns a list of Feature; raise an exception to refuse") from None
        except Exception as exc:  # the definition's own code: any error is the definition's
            raise DepthfixError(f"{where} failed: {type(exc).__name__}: {exc}",
                                hint=f"fix {self.path.name}, or the parameters it was given (--set)") from None
        if not isinstance(out, list | tuple):
            raise DepthfixError(f"{where} returned {type(out).__name__}, not a list of Feature",
                                hint="end build(ctx) with `return [Feature(...), ...]`")
        wrong = sorted({type(f).__name__ for f in out if not isinstance(f, Feature)})
        if wrong:
            raise DepthfixError(f"{where} returned a list holding {', '.join(wrong)}; every item must be a Feature")
        return list(out)

    @property
    def sha256(self) -> str:
        """Hash of the definition's bytes (and of every file it reads, in order)."""
        h = hashlib.sha256(self.path.read_bytes())
        for extra in self.sources:
            h.update(hashlib.sha256(extra.read_bytes()).digest())
        return h.hexdigest()

    def base_params(self) -> FixtureParams:
        """The shared parameters with this definition's own defaults."""
        try:
            return FixtureParams().replace(dict(self.fixture_defaults))
        except TypeError as exc:
            raise DepthfixError(f"{self.path.name}: FIXTURE has an unknown key: {exc}",
                                hint="known: " + ", ".join(FixtureParams.names())) from None
