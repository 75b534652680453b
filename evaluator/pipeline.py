"""The evaluator's library entry points: :func:`load` the inputs and :func:`evaluate` them.

>>> result = evaluate(capture_path, bundle_path)
>>> round(result.measurements.totals.errors.rmse_mm, 2), result.pattern_check.mismatch
(0.02, False)
>>> inputs = load(capture_path, bundle_path)
>>> evaluate(inputs, options=EvaluateOptions(corners="paper")).registration.corners.method
'paper'

:func:`evaluate` runs the frame engine (:class:`~depthfix.evaluator.engine.FrameEvaluator`):
detection, 3D corners, registration, crop, distances, the pattern check and
the metrics, then the colour-only pose, absolute accuracy, the DQT's plane
metrics and the feature fits (:mod:`depthfix.evaluator.metrology.stage`); a sequence capture is
evaluated frame by frame and through its temporal-median frame
(:mod:`depthfix.evaluator.sequences`). It takes paths, an :class:`Inputs` or
loaded objects, and always records the input files (and the as-built and
scan files of :mod:`depthfix.evaluator.references.loading`). It computes on one
BLAS thread and one OpenCV thread (:mod:`depthfix.threadpools`). Computing ends with a
:class:`~depthfix.evaluator.result.Result`; serialising is the result's
(:meth:`~depthfix.evaluator.result.Result.to_json`,
:func:`~depthfix.evaluator.result.write_result`).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from depthfix.bundle import FIXTURE_FILE, Bundle, load_bundle
from depthfix.capture import CAPTURE_FILE, FRAMES_DIR, Capture, capture_files, capture_kind, hash_inputs, read_found
from depthfix.errors import DepthfixError, ParameterError
from depthfix.evaluator.engine import Clock, FrameEvaluator, FrameRefused
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.provenance import provenance
from depthfix.evaluator.references.loading import load_references
from depthfix.evaluator.result import Result
from depthfix.jsonio import read_object
from depthfix.progress import ProgressLike
from depthfix.sequence import Sequence, open_sequence
from depthfix.threadpools import one_thread_each

__all__ = ["Inputs", "as_inputs", "evaluate", "load"]


@dataclass(frozen=True)
class Inputs:
    """A loaded capture and bundle, with the files they came from.

    Attributes
    ----------
    capture : Capture
    bundle : Bundle
    files : dict
        ``{role: path}`` of every input file, for hashing.
    layout : str
        The capture's kind: ``"frame"``, ``"sequence"`` or ``"published"``
        (``"memory"`` for a capture whose files are unknown).
    notes : tuple of str
        What the loading chose on the user's behalf; :func:`evaluate` copies
        them into ``result.json``'s ``notes``.
    sequence : Sequence or None
        A sequence capture to evaluate whole (every frame and the
        temporal-median frame); ``capture`` is then its frame 0.
    """

    capture: Capture
    bundle: Bundle
    files: dict[str, Path]
    layout: str
    notes: tuple[str, ...] = ()
    sequence: Sequence | None = None


def load(capture: str | os.PathLike[str], bundle: Bundle | str | os.PathLike[str], *,
         depth_scale: float | None = None,
         image: str | os.PathLike[str] | None = None, intrinsics: str | os.PathLike[str] | None = None,
         frame: int | None = None) -> Inputs:
    """Load a capture (any layout of :mod:`depthfix.capture`) and a bundle.

    Parameters
    ----------
    capture : path
        A capture folder (``color.png``, ``depth.png``, ``intrinsics.json``),
        a sequence folder (``capture.json``, ``frames/``), or the published
        layout: a ``.ply`` file or a folder with one, beside an image of the
        same stem and ``camera_matrix.json``.
    bundle : Bundle or path
        The bundle folder (or its ``fixture.json``; file hashes are checked),
        or a loaded bundle.
    depth_scale : float, optional
        Capture folder: metres per depth unit, overriding ``intrinsics.json``.
        Published layout: PLY units per mm (default 0.001, a cloud in metres).
    image, intrinsics : path, optional
        Published layout: override the image and ``camera_matrix.json`` found.
    frame : int, optional
        Sequence: the one frame to evaluate; without it the whole sequence
        is (:attr:`Inputs.sequence`).

    Returns
    -------
    Inputs

    Examples
    --------
    >>> inputs = load(capture_path, bundle_path)
    >>> inputs.layout, inputs.bundle.name, sorted(inputs.files)
    ('frame', 'vertical-cylinders', ['color.png', 'depth.png', 'fixture.json', 'intrinsics.json', 'truth.json'])
    """
    found = capture_files(capture, frame=frame, image=image, intrinsics=intrinsics)
    b = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
    seq = None
    if found.kind == "sequence" and frame is None:
        seq = open_sequence(found, depth_scale=depth_scale)
        cap = seq.frame(0)
    else:
        cap = read_found(found, depth_scale)
    files = {**found.files, FIXTURE_FILE: b.root / FIXTURE_FILE}
    return Inputs(capture=cap, bundle=b, files=files, layout=found.kind, sequence=seq,
                  notes=seq.notes if seq is not None else ())


def _capture_files(capture: Capture) -> tuple[str, dict[str, Path], tuple[str, ...]]:
    """The layout and files of a capture read from disk, found again from its ``source``."""
    src = capture.source
    if src is None:
        return "memory", {}, ("the capture was given in memory: its files are not recorded in inputs",)
    try:
        found = capture_files(src)
        return found.kind, dict(found.files), ()
    except DepthfixError:
        pass
    seq = src.parent.parent
    if src.parent.name == FRAMES_DIR and capture_kind(seq) == "sequence":  # a sequence's frame folder
        whole = capture_files(seq)
        if src.name in whole.frames:  # the folder's own files and this frame's
            prefix = f"{FRAMES_DIR}/{src.name}/"
            return "sequence", {k: v for k, v in whole.files.items() if "/" not in k or k.startswith(prefix)}, ()
    return "memory", {}, (f"the files of capture {src} could not be listed: they are not recorded in inputs",)


def as_inputs(capture: Inputs | Capture | str | os.PathLike[str], bundle: Bundle | str | os.PathLike[str] | None = None,
              files: Mapping[str, Path] | None = None) -> Inputs:
    """What :func:`evaluate` accepts, as :class:`Inputs` (see :func:`evaluate`)."""
    if isinstance(capture, Inputs):
        if bundle is not None or files is not None:
            raise ParameterError("bundle", bundle, "must be left out when capture is an Inputs (it has its bundle)")
        return capture
    if bundle is None:
        raise ParameterError("bundle", bundle, "is needed: the bundle folder, or a loaded Bundle")
    if isinstance(capture, str | os.PathLike):
        if files is not None:
            raise ParameterError("files", files, "must be left out when capture is a path (its files are found)")
        return load(capture, bundle)
    if not isinstance(capture, Capture):
        raise ParameterError("capture", type(capture).__name__, "must be a path, an Inputs or a Capture")
    b = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
    if files is not None:
        layout, found, notes = "memory", {k: Path(v) for k, v in files.items()}, ()
    else:
        layout, found, notes = _capture_files(capture)
    return Inputs(capture=capture, bundle=b, files={**found, FIXTURE_FILE: b.root / FIXTURE_FILE},
                  layout=layout, notes=notes)


def evaluate(capture: Inputs | Capture | str | os.PathLike[str], bundle: Bundle | str | os.PathLike[str] | None = None,
             options: EvaluateOptions | None = None, files: Mapping[str, Path] | None = None, *,
             progress: ProgressLike = False) -> Result:
    """Measure a capture against its bundle.

    Parameters
    ----------
    capture : Inputs, path or Capture
        What :func:`load` returns; or a capture path (loaded with
        :func:`load`: a sequence folder is evaluated whole); or a loaded
        capture (a depth image or, for the published layout, a point cloud).
    bundle : Bundle or path, optional
        Needed unless ``capture`` is an :class:`Inputs`.
    options : EvaluateOptions, optional
    files : mapping, optional
        With a loaded capture: ``{role: path}`` of its files. By default they
        are found again from ``capture.source``, so the inputs are always
        recorded (with a note when they cannot be).
    progress : bool or callable
        A whole sequence: report each frame evaluated (:mod:`depthfix.progress`).

    Returns
    -------
    Result
        For a whole sequence (:mod:`depthfix.evaluator.sequences`), the
        result of its temporal-median frame with the per-frame and temporal
        figures in :attr:`Result.sequence` (its headline, ``Result.totals``,
        is the median over the frames). ``device`` and ``settings`` come
        from ``capture.json`` or a simulated frame's ``truth.json``
        (:mod:`depthfix.evaluator.provenance`).

    Raises
    ------
    DepthfixError
        Too few markers, a failed registration or an empty crop (a sequence:
        in its temporal-median frame, or in every frame); a bad as-built file
        or a reference scan that does not register.
    PatternMismatchError
        The capture does not look like the bundle's pattern (most likely the
        wrong bundle), unless ``options.allow_mismatch``.
    ParameterError
        A combination of arguments it cannot take.

    Examples
    --------
    >>> from depthfix.bundle import load_bundle
    >>> from depthfix.capture import read_capture
    >>> result = evaluate(read_capture(capture_path), load_bundle(bundle_path))
    >>> sorted(result.inputs) == sorted(load(capture_path, bundle_path).files)
    True
    """
    inp = as_inputs(capture, bundle, files)
    opt = options or EvaluateOptions()
    with one_thread_each():  # small products and images: the libraries' pools cost more than they save
        clock = Clock()
        refs = load_references(inp.bundle, opt)
        files = {**inp.files, **refs.files()}
        if inp.sequence is not None:
            from depthfix.evaluator.sequences import evaluate_sequence  # a single frame never needs it

            stop = threading.Event()  # the files are hashed while the frames are evaluated, given up if they fail
            with ThreadPoolExecutor(1, thread_name_prefix="depthfix-hash") as hasher:
                hashed = hasher.submit(hash_inputs, files, stop)
                try:
                    result = evaluate_sequence(inp.sequence, inp.bundle, refs, opt, hashed, inp.notes,
                                               progress=progress)
                finally:
                    stop.set()  # done by now if it succeeded
        else:
            inputs = hash_inputs(files)
            clock.lap("inputs")
            engine = FrameEvaluator(inp.bundle, options=opt, references=refs, track=False)
            try:
                result = engine.evaluate(inp.capture, inputs=inputs, notes=inp.notes, clock=clock)
            except FrameRefused as exc:  # the stage's own error, as a library caller knows it
                raise exc.error from exc.error.__cause__
    device, settings = provenance(_capture_record(inp))
    return replace(result, device=device, settings=settings)


def _capture_record(inp: Inputs) -> Mapping[str, Any] | None:
    """The capture's ``capture.json`` record, or a simulated frame's made from its ``truth.json`` (else None)."""
    if inp.sequence is not None:
        return inp.sequence.record
    if CAPTURE_FILE in inp.files:
        return read_object(inp.files[CAPTURE_FILE], "capture record")
    truth = inp.capture.truth
    if truth is not None and isinstance(truth.record.get("simulator"), Mapping):
        from depthfix.simulator.info import simulated_info

        return simulated_info(truth.record).to_json()
    return None
