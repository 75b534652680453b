"""What the registries' conformance tests build each entry from: parameters taken from the definitions.

A noise model's required parameters are its dataclass fields without a default; each gets an example
value of its type (a type with no example here fails loudly, so a model with a new kind of parameter
adds one rather than being skipped).
"""

from __future__ import annotations

import dataclasses
from typing import Any

# one in-range example per parameter type: small enough for every bound the models check
EXAMPLE_BY_TYPE: dict[str, Any] = {"float": 0.5, "int": 3, "bool": True}


def required_fields(cls: type) -> list[dataclasses.Field]:
    """The dataclass fields of ``cls`` that have no default (the parameters a user must give)."""
    return [f for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]


def example_value(f: dataclasses.Field) -> Any:
    """An example value of the field's type (its annotation's name)."""
    kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    if kind not in EXAMPLE_BY_TYPE:
        raise AssertionError(f"field {f.name}: no example value for type {kind!r}; add one to EXAMPLE_BY_TYPE")
    return EXAMPLE_BY_TYPE[kind]


def spec_text(name: str, values: dict[str, Any]) -> str:
    """The command-line form ``NAME:FIELD=VALUE,...`` of a noise model and its parameters."""
    def text(v: Any) -> str:
        return str(v).lower() if isinstance(v, bool) else repr(v)

    return name + (":" + ",".join(f"{k}={text(v)}" for k, v in values.items()) if values else "")


def noise_spec(name: str, cls: type) -> str:
    """``--noise`` text that makes the model ``cls`` with its required parameters only."""
    return spec_text(name, {f.name: example_value(f) for f in required_fields(cls)})
