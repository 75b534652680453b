"""What a results folder already holds: the resume check, the batch's lock, and leftovers of killed runs.

A results folder (``evaluate-batch --out``) is recognised as one by its
``campaign.json`` (written when a batch starts and again when it ends), by a
batch's lock, or by holding only depthfix result folders. A capture's result
is up to date when its ``result.json`` (or ``error.json``) records the same
input hashes, evaluation parameters and groups as the capture has now.

>>> import tempfile, pathlib
>>> out = pathlib.Path(tempfile.mkdtemp())
>>> is_results_folder(out)  # empty
True
>>> _ = (out / "notes.txt").write_text("mine")
>>> is_results_folder(out)
False
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import socket
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from depthfix.atomic import is_depthfix_output, pid_alive
from depthfix.campaign.results import (
    CAMPAIGN_KEY,
    ERROR_FILE,
    ERROR_SCHEMA,
    ERRORS_FILE,
    INDEX_FILE,
    RESULT_FILE,
    RESULT_SCHEMA,
)
from depthfix.errors import DepthfixError
from depthfix.jsonio import read_object

__all__ = ["INDEX_SCHEMA", "LOCK_FILE", "batch_lock", "clean_temporaries", "is_results_folder", "result_state"]

LOCK_FILE = ".evaluate-batch.lock"
INDEX_SCHEMA = "depthfix.campaign/1"
_TEMP = re.compile(r"^\..+\.(\d+)\.(.+\.tmp|old)$")


def _normal(obj: Any) -> Any:
    return json.loads(json.dumps(obj, sort_keys=True))


def _same_inputs(recorded: Any, current: Mapping[str, Mapping[str, str]]) -> bool:
    if not isinstance(recorded, dict):
        return False
    try:
        return {k: v["sha256"] for k, v in recorded.items()} == {k: v["sha256"] for k, v in current.items()}
    except (KeyError, TypeError):
        return False


def result_state(folder: Path, inputs: Mapping[str, Mapping[str, str]], parameters: Mapping[str, Any],
                 groups: Mapping[str, str]) -> tuple[str, str]:
    """``("fresh" | "failed" | "stale", message)`` of one capture's result folder.

    ``fresh``: a result of these inputs, parameters and groups (with its
    ``errors.ply``); ``failed``: a recorded :class:`DepthfixError` of them
    (``message`` is its first line); ``stale``: anything else, including a
    crash, which is always run again, and a result of schema
    ``depthfix.result/1`` (read by compare and report, but without the
    metrology this evaluator adds, so a batch evaluates it again once).
    """
    params = _normal(dict(parameters))
    for name, schema in ((RESULT_FILE, RESULT_SCHEMA), (ERROR_FILE, ERROR_SCHEMA)):
        path = folder / name
        if not path.is_file():
            continue
        try:
            data = read_object(path)
        except DepthfixError:
            return "stale", ""
        if data.get("schema") != schema:
            return "stale", ""
        camp = data.get(CAMPAIGN_KEY)
        if not (_same_inputs(data.get("inputs"), inputs) and data.get("parameters") == params
                and isinstance(camp, dict) and camp.get("groups") == dict(groups)):
            return "stale", ""
        if name == RESULT_FILE:
            return ("fresh", "") if (folder / ERRORS_FILE).is_file() else ("stale", "")
        err = data.get("error")
        if isinstance(err, dict) and err.get("kind") == "depthfix":
            return "failed", str(err.get("message") or "").splitlines()[0] if err.get("message") else ""
        return "stale", ""
    return "stale", ""


def is_results_folder(folder: Path) -> bool:
    """Whether ``folder`` is new, empty, or a results folder a batch wrote (so a batch may write into it)."""
    if not folder.exists():
        return True
    if not folder.is_dir():
        return False
    entries = [e for e in folder.iterdir() if not _TEMP.match(e.name)]
    if not entries or (folder / LOCK_FILE).exists():
        return True
    try:
        if read_object(folder / INDEX_FILE).get("schema") == INDEX_SCHEMA:
            return True
    except DepthfixError:
        pass
    return all(e.is_dir() and not e.is_symlink() and is_depthfix_output(e) for e in entries)


@contextlib.contextmanager
def batch_lock(results: Path) -> Iterator[None]:
    """Hold ``results/.evaluate-batch.lock``; take it over from a process that died.

    Raises
    ------
    DepthfixError
        If a batch that still runs on this machine holds it.
    """
    path = results / LOCK_FILE
    me = f"{os.getpid()} {socket.gethostname()}\n"
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                pid_text, host = [*path.read_text(encoding="utf-8").split(), "", ""][:2]
                pid = int(pid_text)
            except (OSError, ValueError, UnicodeDecodeError):
                pid, host = -1, ""
            if pid > 0 and host == socket.gethostname() and pid_alive(pid):
                raise DepthfixError(f"another depthfix evaluate-batch (pid {pid}) is writing to {results}",
                                    hint="wait for it to finish, or choose another --out") from None
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(me)
        break
    else:
        raise DepthfixError(f"cannot lock {results}", hint="remove " + str(path))
    try:
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def clean_temporaries(results: Path) -> int:
    """Remove the temporary folders and files that processes no longer running left; return how many."""
    removed = 0
    for dirpath, dirnames, filenames in os.walk(results):
        for name in [*dirnames, *filenames]:
            m = _TEMP.match(name)
            if not m or pid_alive(int(m.group(1))):
                continue
            path = Path(dirpath) / name
            if name in dirnames:
                shutil.rmtree(path, ignore_errors=True)
                dirnames.remove(name)
            else:
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
            removed += 1
    return removed
