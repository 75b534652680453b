"""Find the captures of a campaign and the group each belongs to.

A campaign is a folder tree of capture folders, of any kind the capture
contract knows (:func:`depthfix.capture.capture_kind`): a single frame
(``color.png``, ``depth.png``, ``intrinsics.json``), a sequence
(``capture.json``, ``frames/``) or the published layout (one ``.ply`` with
``camera_matrix.json``). Its path below the campaign root names its group, one
field per folder level. The default layout is ``{camera}/{fixture}/{sample}``,
which is what ``depthfix simulate BUNDLE --n 3 --out ROOT/D415/<fixture>``
writes.

Symbolic links to folders are followed (a link back into the folders above
it is a loop and is passed over). Whatever is passed over is said, with the
reason, in :attr:`Campaign.ignored`: such a loop, a link to nothing, a folder
that cannot be read, a folder with some of a capture's files but not all, or
a recording (``.bag``, ``.db3``, ``.mcap``, ``.mkv``, a ROS 2 bag folder),
with the ``depthfix import`` that makes it a capture. Recordings are not
imported on the fly: that would write into ROOT, an input, and decode every
recording on every run.

A ``campaign.toml`` at the root names another layout and maps folder names to
bundles::

    layout = "{distance}/{camera}/{fixture}/{sample}"

    [fixtures]            # optional: {fixture} folder name -> bundle folder
    cyl = "vertical-cylinders"

    [groups]              # optional: fixed fields for every capture
    site = "lab-2"

Every level is one ``{field}``; ``fixture`` must be a level or a fixed group,
and ``sample`` may be omitted (one sample per group). Bundles are looked up
as ``FIXTURES/<name>/fixture.json``; a ``[fixtures]`` value may also be a
path, relative to the campaign root.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from depthfix.bundle import FIXTURE_FILE
from depthfix.campaign.results import printable
from depthfix.capture import (
    CAMERA_MATRIX_FILE,
    CAPTURE_FILE,
    COLOR_FILE,
    DEPTH_FILE,
    INTRINSICS_FILE,
    capture_files,
    capture_kind,
)
from depthfix.errors import DepthfixError

__all__ = ["CAMPAIGN_FILE", "DEFAULT_LAYOUT", "RECORDING_SUFFIXES", "Campaign", "CaptureRef", "discover",
           "find_captures", "parse_layout"]

CAMPAIGN_FILE = "campaign.toml"
DEFAULT_LAYOUT = "{camera}/{fixture}/{sample}"
_FIELD = re.compile(r"^\{([A-Za-z_][A-Za-z0-9_]*)\}$")


@dataclass(frozen=True)
class CaptureRef:
    """One capture of a campaign.

    Attributes
    ----------
    path : Path
        The capture folder.
    rel : PurePosixPath
        Its path below the campaign root; results go to the same path below
        the results folder.
    groups : mapping
        ``{field: value}``, always with ``fixture`` and ``sample``.
    bundle : Path
        The fixture's bundle folder.
    layout : str
        The capture's kind (:data:`depthfix.capture.CAPTURE_KINDS`).
    """

    path: Path
    rel: PurePosixPath
    groups: Mapping[str, str]
    bundle: Path
    layout: str = "frame"


@dataclass(frozen=True)
class Campaign:
    """The captures found under a root.

    Attributes
    ----------
    root : Path
    fields : tuple of str
        The layout's fields, one per folder level.
    captures : tuple of CaptureRef
        In path order.
    config : dict
        The parsed ``campaign.toml`` (empty without one).
    ignored : tuple of (PurePosixPath, str)
        Folders (and links) below the root that were passed over, and why:
        a symbolic-link loop, a link to nothing, an unreadable folder, a
        folder with some of a capture's files but not all.
    """

    root: Path
    fields: tuple[str, ...]
    captures: tuple[CaptureRef, ...]
    config: dict[str, Any] = field(default_factory=dict)
    ignored: tuple[tuple[PurePosixPath, str], ...] = ()


def parse_layout(layout: str) -> tuple[str, ...]:
    """Fields of a layout string such as ``"{camera}/{fixture}/{sample}"``.

    >>> parse_layout("{distance}/{camera}/{fixture}/{sample}")
    ('distance', 'camera', 'fixture', 'sample')
    >>> parse_layout("{camera}/cyl")
    Traceback (most recent call last):
    ...
    depthfix.errors.DepthfixError: layout '{camera}/cyl': level 'cyl' must be one {field}
      hint: e.g. layout = "{camera}/{fixture}/{sample}"

    Raises
    ------
    DepthfixError
        If a level is not exactly one ``{field}`` or a field repeats.
    """
    levels = [p for p in str(layout).strip().strip("/").split("/")]
    fields = []
    for level in levels:
        m = _FIELD.match(level.strip())
        if not m:
            raise DepthfixError(f"layout {layout!r}: level {level!r} must be one {{field}}",
                                hint='e.g. layout = "{camera}/{fixture}/{sample}"')
        fields.append(m.group(1))
    if len(set(fields)) != len(fields):
        raise DepthfixError(f"layout {layout!r} repeats a field")
    return tuple(fields)


def _read_config(root: Path) -> dict[str, Any]:
    path = root / CAMPAIGN_FILE
    if not path.is_file():
        return {}
    try:
        config = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise DepthfixError(f"cannot read {path}: {exc}",
                            hint="it must be TOML; see depthfix evaluate-batch --help") from None
    unknown = sorted(set(config) - {"layout", "fixtures", "groups"})
    if unknown:
        raise DepthfixError(f"{path}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}",
                            hint="campaign.toml knows layout, [fixtures] and [groups]")
    for key in ("fixtures", "groups"):
        if key in config and not (isinstance(config[key], dict)
                                  and all(isinstance(v, str | int | float) for v in config[key].values())):
            raise DepthfixError(f"{path}: [{key}] must map names to strings")
    return config


def _layout(root: Path, config: Mapping[str, Any]) -> tuple[tuple[str, ...], dict[str, str], dict[str, str]]:
    """``(fields, fixed groups, fixture mapping)`` of a campaign's configuration."""
    fields = parse_layout(str(config.get("layout", DEFAULT_LAYOUT)))
    fixed = {str(k): str(v) for k, v in config.get("groups", {}).items()}
    clash = sorted(set(fixed) & set(fields))
    if clash:
        raise DepthfixError(f"{root / CAMPAIGN_FILE}: [groups] {', '.join(clash)} is also a layout level")
    if "fixture" not in fields and "fixture" not in fixed:
        raise DepthfixError(f"layout {_layout_text(fields)} has no {{fixture}} level",
                            hint='add {fixture} to the layout, or set fixture = "NAME" under [groups]')
    return fields, fixed, {str(k): str(v) for k, v in config.get("fixtures", {}).items()}


def _layout_text(fields: tuple[str, ...]) -> str:
    return "/".join("{" + f + "}" for f in fields)


_CAPTURE_NAMES = frozenset({COLOR_FILE, DEPTH_FILE, INTRINSICS_FILE, CAPTURE_FILE, CAMERA_MATRIX_FILE})
RECORDING_SUFFIXES = (".bag", ".db3", ".mcap", ".mkv")
"""Files of the recordings ``depthfix import`` reads (RealSense, ROS 1 and 2, Azure Kinect): listed as ignored."""


def _recording(path: Path) -> str:
    return (f"a recording, which evaluate-batch does not read; `depthfix import {path} --out FOLDER` makes it a "
            "sequence capture (place FOLDER where its group belongs under ROOT)")


def _why_not_a_capture(folder: Path) -> str:
    try:
        capture_files(folder)
    except DepthfixError as exc:
        return exc.message
    return "not a complete capture"


def find_captures(root: Path, exclude: Path | None = None
                  ) -> tuple[list[tuple[Path, str]], list[tuple[PurePosixPath, str]]]:
    """Every capture folder under ``root`` and its kind, and the folders passed over with the reason.

    Symbolic links to folders are followed, except one that leads back into
    the folders above it (a loop). Hidden folders (temporaries) and
    ``exclude`` are not searched. Passed over, with a reason: a loop, a link to
    nothing, a folder that cannot be read, a folder holding some of a
    capture's files but not all of them, and a recording (:data:`RECORDING_SUFFIXES`
    or a ROS 2 bag folder).

    Parameters
    ----------
    root : Path
    exclude : Path, optional
        A folder not to search (the results folder, when it lies inside ``root``).

    Returns
    -------
    found : list of (Path, str)
        Capture folders (below ``root``, through links as found) and their kinds.
    ignored : list of (PurePosixPath, str)
        Paths below ``root`` and why each was passed over.
    """
    skip = exclude.resolve() if exclude is not None else None
    found: list[tuple[Path, str]] = []
    ignored: list[tuple[PurePosixPath, str]] = []

    def rel(path: str | Path) -> PurePosixPath:
        return PurePosixPath(Path(path).relative_to(root).as_posix())

    def unreadable(err: OSError) -> None:
        ignored.append((rel(err.filename), f"cannot be read: {err.strerror}"))

    above: dict[str, frozenset[Path]] = {os.fspath(root): frozenset({root.resolve()})}
    for dirpath, dirnames, filenames in os.walk(root, onerror=unreadable, followlinks=True):
        here = Path(dirpath)
        if skip is not None and here.resolve() == skip:
            dirnames[:] = []
            continue
        chain = above.pop(dirpath, frozenset({here.resolve()}))
        keep = []
        for d in sorted(d for d in dirnames if not d.startswith(".")):
            sub = here / d
            real = sub.resolve()
            if sub.is_symlink() and real in chain:
                ignored.append((rel(sub), f"a symbolic link back to {real}, a folder above it (a loop)"))
                continue
            keep.append(d)
            above[os.path.join(dirpath, d)] = chain | {real}
        dirnames[:] = keep
        for name in filenames:
            if (here / name).is_symlink() and not (here / name).exists():
                ignored.append((rel(here / name), f"a symbolic link to {os.readlink(here / name)}, which does not "
                                                  "exist"))
        if "metadata.yaml" in filenames and any(n.lower().endswith((".db3", ".mcap")) for n in filenames):
            ignored.append((rel(here), _recording(here)))  # a ROS 2 bag folder: one recording
            dirnames[:] = []
            continue
        ignored += [(rel(here / n), _recording(here / n)) for n in sorted(filenames)
                    if n.lower().endswith(RECORDING_SUFFIXES) and not n.startswith(".")]
        kind = capture_kind(here, filenames)
        if kind is not None:
            found.append((here, kind))
            dirnames[:] = []
        elif not dirnames and (_CAPTURE_NAMES & set(filenames) or any(n.lower().endswith(".ply") for n in filenames)):
            ignored.append((rel(here), _why_not_a_capture(here)))
    return found, ignored


def discover(root: str | Path, fixtures: str | Path, *, exclude: str | Path | None = None) -> Campaign:
    """Find every capture under ``root`` and its bundle.

    Parameters
    ----------
    root : path
        The campaign root.
    fixtures : path
        The folder holding the bundles (``depthfix generate --out``).
    exclude : path, optional
        A folder to skip (the results folder, when it lies inside ``root``).

    Returns
    -------
    Campaign
        With the folders passed over, and why, in ``ignored`` (see :func:`find_captures`).

    Raises
    ------
    DepthfixError
        If ``root`` holds no capture, a capture's path does not fit the
        layout, two captures fall in one group, or a fixture has no bundle;
        every problem is listed at once.
    """
    root = Path(root)
    if not root.is_dir():
        raise DepthfixError(f"campaign folder {root} not found")
    fixtures_root = Path(fixtures)
    if not fixtures_root.is_dir():
        raise DepthfixError(f"fixtures folder {fixtures_root} not found",
                            hint="pass the --out folder of depthfix generate (it holds one folder per bundle)")
    config = _read_config(root)
    fields, fixed, mapping = _layout(root, config)
    found, ignored = find_captures(root, Path(exclude) if exclude is not None else None)
    if not found:
        raise DepthfixError(
            f"no captures found under {root}", problems=[f"{p}: {why}" for p, why in ignored],
            hint="a capture folder holds color.png, depth.png and intrinsics.json (or a .ply with "
                 "camera_matrix.json), laid out as <camera>/<fixture>/<sample>/ or as campaign.toml says")
    captures, problems = _assign(root, found, fields, fixed, mapping, fixtures_root)
    if problems:
        raise DepthfixError(f"the campaign under {root} does not fit its layout", problems=problems,
                            hint=f"lay captures out as {_layout_text(fields)}, name the layout "
                                 f"in {CAMPAIGN_FILE}, or build the missing bundles with depthfix generate")
    return Campaign(root=root, fields=fields, captures=tuple(captures), config=config, ignored=tuple(ignored))


def _assign(root: Path, found: list[tuple[Path, str]], fields: tuple[str, ...], fixed: Mapping[str, str],
            mapping: Mapping[str, str], fixtures_root: Path) -> tuple[list[CaptureRef], list[str]]:
    """Each capture's groups and bundle, and every problem found."""
    problems: list[str] = []
    captures: list[CaptureRef] = []
    seen: dict[tuple[tuple[str, str], ...], PurePosixPath] = {}
    bundles: dict[str, Path] = {}
    for path, kind in found:
        rel = PurePosixPath(path.relative_to(root).as_posix())
        parts = rel.parts if str(rel) != "." else ()
        if len(parts) != len(fields):
            problems.append(f"{rel}: {len(parts)} folder level{'s' if len(parts) != 1 else ''} but the layout "
                            f"{_layout_text(fields)} has {len(fields)}")
            continue
        groups = {**fixed, **dict(zip(fields, parts, strict=True))}
        groups.setdefault("sample", "")
        key = tuple(sorted(groups.items()))
        if key in seen:
            problems.append(f"{rel} and {seen[key]} fall in the same group")
            continue
        seen[key] = rel
        name = groups["fixture"]
        if name not in bundles:
            target = mapping.get(name, name)
            candidate = fixtures_root / target
            if target in mapping.values() and not (candidate / FIXTURE_FILE).is_file():
                candidate = root / target
            bundles[name] = candidate
            if not (candidate / FIXTURE_FILE).is_file():
                problems.append(f"fixture {name!r} has no bundle: {candidate / FIXTURE_FILE} not found")
        captures.append(CaptureRef(path=path, rel=rel, groups=groups, bundle=bundles[name], layout=kind))
    return captures, [printable(p) for p in problems]
