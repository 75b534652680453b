"""The bundle a benchmark measures on: the folder given with ``--bundle``, or the built-in built for the run."""

from __future__ import annotations

from pathlib import Path

__all__ = ["given_or_built"]


def given_or_built(given: str | None, folder: Path, name: str = "vertical-cylinders") -> Path:
    """``given`` as a path, or the built-in ``name`` built into ``folder`` (the run's temporary folder).

    Parameters
    ----------
    given : str or None
        ``--bundle``'s value.
    folder : Path
        Where the built-in is written when none is given.
    name : str
        The built-in fixture.
    """
    if given:
        return Path(given)
    from depthfix.generator import build_bundle

    return Path(build_bundle(name, folder))
