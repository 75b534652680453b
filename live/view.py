"""``depthfix view RESULT_DIR``: an evaluation shown in the live run's Rerun layout.

:func:`view_result` reads ``result.json``, checks that the capture and the
bundle it names are still the files that were evaluated (their SHA-256), and
plays the capture (one frame, or every frame of a sequence) through the live
loop with the recorded parameters into a :class:`~depthfix.live.rerunview.RerunSink`:
the same panes, images and plots as ``depthfix live --rerun``. The figures
are the live evaluator's, which equal a full evaluation within 0.5 % of the
RMSE (``tests/test_live.py``); ``result.json`` stays the record.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from depthfix.errors import DepthfixError

__all__ = ["ViewInputs", "view_inputs", "view_result"]


@dataclass(frozen=True)
class ViewInputs:
    """What a result was evaluated from.

    Attributes
    ----------
    capture : Path
        The capture or sequence folder.
    bundle : Path
    options : EvaluateOptions
        The recorded parameters.
    """

    capture: Path
    bundle: Path
    options: Any


def _options(params: Mapping[str, Any], where: Path) -> Any:
    from depthfix.evaluator.options import EvaluateOptions
    from depthfix.tolerances import Tolerances

    try:
        options = EvaluateOptions(corners=params["corners"], register=params["register"],
                                  tolerance_mm=params["tolerance_mm"], crop_tolerance_mm=params["crop_tolerance_mm"],
                                  seed=params["seed"], allow_mismatch=params["allow_mismatch"],
                                  tolerances=Tolerances(**params["tolerances"]), as_built=tuple(params["as_built"]),
                                  reference=tuple(params["reference"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise DepthfixError(f"{where}: its parameters cannot be read ({exc})",
                            hint="evaluate the capture again with this depthfix") from None
    if options.to_json() != dict(params):
        raise DepthfixError(f"{where}: its parameters cannot be reproduced by this depthfix",
                            hint="evaluate the capture again with this depthfix")
    return options


def view_inputs(result_dir: str | Path) -> ViewInputs:
    """The capture, bundle and parameters of a result folder, the files checked unchanged.

    Raises
    ------
    DepthfixError
        No ``result.json``, a schema this depthfix does not read, an input
        missing or changed since the evaluation, a published-layout capture.
    """
    from depthfix.evaluator.result import READABLE_SCHEMAS, RESULT_FILE
    from depthfix.hashing import sha256_file
    from depthfix.jsonio import read_object

    folder = Path(result_dir)
    path = folder / RESULT_FILE
    if not path.is_file():
        raise DepthfixError(f"{folder} holds no {RESULT_FILE}", hint="pass a folder written by depthfix evaluate --out")
    data = read_object(path, "result", required=("schema", "inputs", "parameters"))
    if data["schema"] not in READABLE_SCHEMAS:
        raise DepthfixError(f"{path}: schema {data['schema']!r} is not one this depthfix reads",
                            hint="evaluate the capture again with this depthfix")
    inputs = {role: v for role, v in data["inputs"].items() if isinstance(v, Mapping) and "path" in v}
    for role, v in inputs.items():
        p = Path(v["path"])
        if not p.is_file():
            raise DepthfixError(f"{p} ({role} of {path}) is missing", hint="put the capture and bundle back")
        if "sha256" in v and sha256_file(p) != v["sha256"]:
            raise DepthfixError(f"{p} changed since {folder} was evaluated",
                                hint="evaluate the capture again, then view the new result")
    anchor = next((inputs[r] for r in ("capture.json", "depth.png") if r in inputs), None)
    if anchor is None or "fixture.json" not in inputs:
        raise DepthfixError(f"{path}: the capture is not a capture or sequence folder (a published layout?)",
                            hint="depthfix view shows captures and sequences evaluated from their folders")
    return ViewInputs(Path(anchor["path"]).parent, Path(inputs["fixture.json"]["path"]).parent,
                      _options(data["parameters"], path))


def view_result(result_dir: str | Path, save: str | Path | None = None, *, force: bool = False,
                spawn: bool = True) -> Path | None:
    """Show a result in the Rerun layout, or write it to ``save`` (an ``.rrd``).

    Parameters
    ----------
    result_dir : path
        A folder written by ``depthfix evaluate --out``.
    save : path, optional
        Write the ``.rrd`` here instead of opening a viewer.
    force : bool
        Replace an existing ``save``.
    spawn : bool
        Without ``save``: start a viewer.

    Returns
    -------
    Path or None
        ``save``.
    """
    from depthfix.live.loop import LiveOptions, run_live
    from depthfix.live.rerunview import RerunSink
    from depthfix.sources.registry import open_recording

    sink = RerunSink(save, force=force, spawn=spawn and save is None, flag="--save")  # the target, checked first
    inputs = view_inputs(result_dir)
    with open_recording(inputs.capture) as source:
        for _ in run_live(source, inputs.bundle, LiveOptions(evaluation=inputs.options), [sink]):
            pass
    return Path(save) if save is not None else None
