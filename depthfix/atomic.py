"""Write a whole output or nothing, and never an input.

Outputs are written into a temporary sibling and moved into place only when
complete, so an error, Ctrl-C or a kill never leaves half a bundle or half a
result behind. The rules, in one place:

- An output is never an input, never holds one and never lies inside an
  input folder, even with ``--force``.
- An existing output is replaced only with ``force``, and only when depthfix
  wrote it: every folder :func:`atomic_directory` makes carries a marker
  (``.depthfix.json``) listing the files depthfix put there. A folder without
  it (someone's home directory, ``.``) is refused. When a depthfix folder is
  replaced, files a user added beside depthfix's own are kept.
- A temporary left by a process that was killed is removed by the next run
  that writes the same output.
- Every output path, a folder or a file, goes through one check before any
  work is done (:func:`check_output`): it names the path and why it cannot be
  written (a file where a folder should be, no permission, a read-only or
  full disk, a folder that takes no files such as ``/proc``). Folders above an
  output are made when it is written, and removed again if it fails.

>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp())
>>> with atomic_directory(root / "out") as tmp:
...     _ = (tmp / "a.txt").write_text("1")
>>> sorted(p.name for p in (root / "out").iterdir())
['.depthfix.json', 'a.txt']
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from depthfix.errors import DepthfixError
from depthfix.interrupts import held_interrupts
from depthfix.jsonio import read_object

__all__ = ["MARKER_FILE", "atomic_directory", "atomic_write_bytes", "atomic_write_json", "check_output",
           "check_target", "is_depthfix_output", "make_parents", "pid_alive", "remove_made", "unwritable"]

_T = TypeVar("_T")

MARKER_FILE = ".depthfix.json"
"""The marker in every folder depthfix writes: ``{"written_by": "depthfix", "files": [...]}``."""

_LEGACY_SCHEMA_FILES = ("fixture.json", "result.json", "error.json", "capture.json", "campaign.json", "demo.json",
                        "truth.json")


def pid_alive(pid: int) -> bool:
    """Whether a process with this id runs on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_depthfix_output(folder: Path) -> bool:
    """Whether ``folder`` is empty or was written by depthfix (and so may be replaced with ``force``).

    A folder carrying the marker qualifies; so does one written before the
    marker existed, recognised by a depthfix schema in its JSON record, or one
    whose every entry is such a folder (``simulate --n``'s ``000/``, ``001/``).
    """
    try:
        entries = list(folder.iterdir())
    except OSError:
        return False
    if not entries or (folder / MARKER_FILE).is_file():
        return True
    for name in _LEGACY_SCHEMA_FILES:
        try:
            data = read_object(folder / name)
        except DepthfixError:
            continue
        if (str(data.get("schema", "")).startswith("depthfix.")
                                       or "R_camera_from_fixture" in data):
            return True
    return all(e.is_dir() and not e.is_symlink() and is_depthfix_output(e) for e in entries)


_REASONS = {
    errno.EROFS: ("is on a read-only file system", "choose a folder on a writable disk"),
    errno.EACCES: ("is not writable (permission denied)", "choose a folder you can write to"),
    errno.EPERM: ("is not writable (operation not permitted)", "choose a folder you can write to"),
    errno.ENOSPC: ("is on a full disk (no space left)", "free some space, or choose a folder on another disk"),
    errno.EDQUOT: ("is on a disk whose quota is used up", "free some space, or choose a folder on another disk"),
    errno.ENOTDIR: ("is not a folder", "choose a path whose folders are folders"),
}


def unwritable(path: str | os.PathLike[str], exc: OSError, where: str | os.PathLike[str] | None = None
               ) -> DepthfixError:
    """The error for an output that cannot be written: the path, the reason and a hint.

    Parameters
    ----------
    path : path
        The output (``--out``, ``--record``, ``--rerun-save``...).
    exc : OSError
        What the system said when depthfix tried.
    where : path, optional
        The folder that refused it, when it is not ``path`` itself.
    """
    where = Path(where if where is not None else path)
    what, hint = _REASONS.get(exc.errno or 0, (f"does not take new files ({exc.strerror or exc})",
                                               "choose a folder on an ordinary disk"))
    return DepthfixError(f"cannot write {path}: {where} {what}", hint=hint)


def _existing_ancestor(path: Path) -> Path:
    """The nearest of ``path`` and the folders above it that exists (``path`` made absolute)."""
    path = Path(os.path.abspath(path))
    while not (path.exists() or path.is_symlink()) and path.parent != path:
        path = path.parent
    return path


def check_output(target: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]] = (), *,
                 into: bool = False) -> None:
    """The one check of every output path: never an input, never inside one, and writable.

    Raises :class:`DepthfixError` when ``target`` is one of ``inputs``, holds
    one or lies inside an input folder, or when its folder cannot take new
    files. The last is tried, not guessed from permission bits: a file is made
    and removed in the nearest existing folder above ``target`` (``/proc``
    refuses it; root passes every permission check), and a disk with no free
    block is full. Missing folders above ``target`` are fine: they are made at
    write time.
    With ``into``, ``target`` is a folder that outputs are written into
    (``generate --out``), and the file is tried in it when it exists.
    """
    target = Path(target)
    out = target.resolve()
    for p in inputs:
        src = Path(p).resolve()
        if src == out or out in src.parents:
            raise DepthfixError(f"the output {target} is or holds the input {p}; writing it would destroy the input",
                                hint="choose an output outside the capture and bundle folders")
        if src.is_dir() and src in out.parents:
            raise DepthfixError(f"the output {target} lies inside the input folder {p}",
                                hint="inputs are never modified; choose an output outside them")
    folder = _existing_ancestor(target if into else target.parent)
    if not folder.is_dir():
        raise unwritable(target, OSError(errno.ENOTDIR, "not a folder"), folder)
    try:
        with held_interrupts():  # a signal between making the probe and removing it would leave it behind
            fd, probe = tempfile.mkstemp(prefix=f".depthfix-probe.{os.getpid()}.", suffix=".tmp", dir=folder)
            try:
                os.write(fd, b"\0")
            finally:
                os.close(fd)
                os.unlink(probe)
        st = os.statvfs(folder) if hasattr(os, "statvfs") else None  # not on Windows
    except OSError as exc:
        raise unwritable(target, exc, folder) from None
    root = getattr(os, "geteuid", lambda: -1)() == 0  # root may use the blocks reserved for it
    if st is not None and (st.f_bfree if root else st.f_bavail) == 0 and st.f_blocks > 0:
        raise unwritable(target, OSError(errno.ENOSPC, "no space left"), folder)


def check_target(target: str | os.PathLike[str], force: bool = False,
                 inputs: Iterable[str | os.PathLike[str]] = ()) -> None:
    """Refuse an output path before any work is done.

    Runs :func:`check_output` (inputs, writability), then raises
    :class:`DepthfixError` when ``target`` is the current folder or one above
    it, when it exists and ``force`` is not set, or when it is a symbolic
    link. A file target (``report --out FILE``) may replace only a file.
    Commands call it early so a long computation is not wasted;
    :func:`atomic_directory` calls it again at write time.
    """
    target = Path(target)
    check_output(target, inputs)
    out, cwd = target.resolve(), Path.cwd().resolve()
    if out == cwd or out in cwd.parents:
        raise DepthfixError(f"the output {target} is the current folder or one above it",
                            hint="name a new folder, e.g. --out results")
    if not (target.exists() or target.is_symlink()):
        return
    if not force:
        raise DepthfixError(f"{target} already exists", hint="pass --force to replace it, or choose another --out")
    if target.is_symlink():
        raise DepthfixError(f"{target} is a symbolic link; depthfix does not replace links",
                            hint="choose another --out")


def make_parents(path: Path) -> list[Path]:
    """Make the folders above ``path``; return those made (deepest first), for :func:`remove_made`."""
    made: list[Path] = []
    parent = Path(path).parent
    while not parent.exists() and parent.parent != parent:
        made.append(parent)
        parent = parent.parent
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        remove_made(made)
        raise unwritable(path, exc, Path(path).parent) from None
    return made


def _temporary(target: Path, make: Callable[..., _T]) -> tuple[list[Path], _T]:
    """``make`` (``tempfile.mkdtemp`` or ``mkstemp``) a hidden temporary beside ``target``, its folders first.

    Returns the folders made (for :func:`remove_made`) and what ``make``
    returned. A folder another writer removed meanwhile (its own output failed)
    is made once more; any other failure is :func:`unwritable`.
    """
    made: list[Path] = []
    for attempt in (0, 1):
        made += make_parents(target)
        try:
            return made, make(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent)
        except FileNotFoundError as exc:
            if attempt:
                remove_made(made)
                raise unwritable(target, exc, target.parent) from None
        except OSError as exc:
            remove_made(made)
            raise unwritable(target, exc, target.parent) from None
    raise AssertionError("unreachable")


def remove_made(made: Iterable[Path]) -> None:
    """Remove the folders :func:`make_parents` made, where they are still empty."""
    for folder in made:
        with contextlib.suppress(OSError):
            folder.rmdir()


def _check_folder_target(target: Path, force: bool) -> None:
    if target.exists() and not target.is_dir():
        raise DepthfixError(f"{target} is a file, not a folder", hint="choose a folder name for --out")
    if force and target.is_dir() and not is_depthfix_output(target):
        raise DepthfixError(f"{target} holds files depthfix did not write; --force replaces only depthfix's own "
                            "outputs", hint="choose another --out, or empty the folder yourself")


def _clean_stale(parent: Path, name: str) -> None:
    """Remove this output's temporaries left by processes that no longer run."""
    pattern = re.compile(rf"^\.{re.escape(name)}\.(\d+)\.(.+\.tmp|old)$")
    try:
        siblings = list(parent.iterdir())
    except OSError:
        return
    for p in siblings:
        m = pattern.match(p.name)
        if m and not pid_alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def _written(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name != MARKER_FILE)


def _previously_written(folder: Path) -> set[str] | None:
    try:
        data = read_object(folder / MARKER_FILE)
        return {str(f) for f in data["files"]}
    except (DepthfixError, KeyError, TypeError):
        return None


@contextlib.contextmanager
def atomic_directory(target: str | os.PathLike[str], force: bool = False,
                     inputs: Iterable[str | os.PathLike[str]] = (), kind: str = "output") -> Iterator[Path]:
    """Yield a temporary folder that becomes ``target`` when the block succeeds.

    Parameters
    ----------
    target : path
        The folder to create.
    force : bool
        Replace an existing depthfix output at ``target``; files in it that
        depthfix did not write are carried over. Without it an existing
        folder is an error and is left untouched.
    inputs : iterable of path
        Files or folders the output is made from (see :func:`check_target`).
    kind : str
        Recorded in the folder's marker (``bundle``, ``result``, ``sequence``...).

    Yields
    ------
    Path
        An empty temporary folder next to ``target``; write everything there.
    """
    target = Path(target)
    inputs = list(inputs)
    check_target(target, force, inputs)
    _check_folder_target(target, force)
    made: list[Path] = []
    tmp: Path | None = None
    old = target.with_name(f".{target.name}.{os.getpid()}.old")
    try:
        with held_interrupts():  # the temporary made and known, or not made: a signal never leaves one behind
            made, tmp_name = _temporary(target, tempfile.mkdtemp)
            tmp = Path(tmp_name)
        _clean_stale(target.parent, target.name)
        tmp.chmod(0o777 & ~_umask())
        yield tmp
        (tmp / MARKER_FILE).write_text(json.dumps({"written_by": "depthfix", "kind": kind, "files": _written(tmp)},
                                                  indent=2) + "\n", encoding="utf-8")
        if target.exists():
            check_target(target, force, inputs)
            _check_folder_target(target, force)
            ours = _previously_written(target) or set()
            for entry in target.iterdir():
                if entry.name != MARKER_FILE and entry.name not in ours and not (tmp / entry.name).exists():
                    entry.rename(tmp / entry.name)  # a user's file beside depthfix's outputs is kept
            target.rename(old)
            tmp.rename(target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(target)
    except BaseException as exc:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        remove_made(made)
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG):
            raise unwritable(target, exc, target.parent) from None
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    if path.is_dir():
        raise DepthfixError(f"{path} is a folder, not a file", hint="name a file for --out")
    made: list[Path] = []
    tmp: str | None = None
    try:
        with held_interrupts():  # as atomic_directory: the temporary file is known before a signal can land
            made, (fd, tmp) = _temporary(path, tempfile.mkstemp)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        remove_made(made)
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG):
            raise unwritable(path, exc, path.parent) from None
        raise


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as canonical JSON (:func:`depthfix.jsonio.dumps`), atomically."""
    from depthfix.jsonio import dumps

    atomic_write_bytes(path, dumps(obj).encode("utf-8"))
