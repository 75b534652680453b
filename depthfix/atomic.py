"""Write a whole output folder or nothing.

Outputs are written into a temporary sibling folder and moved into place only
when complete, so an error or an interruption never leaves half a bundle or
half a result behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from depthfix.errors import DepthfixError

__all__ = ["atomic_directory", "atomic_write_bytes", "atomic_write_json", "check_target"]


def check_target(target: str | os.PathLike[str], force: bool = False,
                 inputs: Iterable[str | os.PathLike[str]] = ()) -> None:
    """Refuse an output path before any work is done.

    Raises :class:`DepthfixError` when ``target`` is or holds one of ``inputs``
    (even with ``force``), or exists and ``force`` is not set. Commands call it
    early so a long computation is not wasted; :func:`atomic_directory` calls
    it again at write time.
    """
    target = Path(target)
    out = target.resolve()
    for p in inputs:
        src = Path(p).resolve()
        if src == out or out in src.parents:
            raise DepthfixError(f"the output folder {target} holds the input {p}; writing it would destroy the input",
                                hint="choose an --out outside the capture and bundle folders")
    if target.exists() and not force:
        raise DepthfixError(f"{target} already exists", hint="pass --force to replace it, or choose another --out")


@contextlib.contextmanager
def atomic_directory(target: str | os.PathLike[str], force: bool = False,
                     inputs: Iterable[str | os.PathLike[str]] = ()) -> Iterator[Path]:
    """Yield a temporary folder that replaces ``target`` when the block succeeds.

    Parameters
    ----------
    target : path
        The folder to create.
    force : bool
        Replace an existing ``target``. Without it an existing folder is an
        error and is left untouched.
    inputs : iterable of path
        Files or folders the output is made from; a ``target`` that is one of
        them or holds one is refused, even with ``force``, so inputs are
        never replaced.

    Yields
    ------
    Path
        An empty temporary folder next to ``target``; write everything there.
    """
    target = Path(target)
    check_target(target, force, inputs)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    tmp.chmod(0o777 & ~_umask())
    try:
        yield tmp
        if target.exists():
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            target.rename(old)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON, atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())
