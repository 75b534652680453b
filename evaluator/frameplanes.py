"""Each evaluated frame of a sequence: its DQT and absolute figures under the temporal-median frame's colour pose.

A sequence's frames share one colour-only pose, that of its temporal-median
frame (:mod:`depthfix.evaluator.sequences`), so these figures vary with each
frame's depth alone. They are measured once every frame is evaluated and the
median frame is: :class:`FramePlanes` holds what all frames share (the DQT
regions, their pixels, rays and ground truth, the range geometry of the pose),
and :func:`per_frame_planes` measures each frame, the second half of the
frames in a forked child (:func:`depthfix.forkhalf.fork_half`: small NumPy work
under the GIL, which a thread cannot take to the other core); the numbers are
those of one process.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.evaluator.framestack import FrameStack
from depthfix.evaluator.metrology.absolute import absolute_accuracy
from depthfix.evaluator.metrology.dqt import dqt_plane_metrics, dqt_regions
from depthfix.evaluator.metrology.rangegeometry import range_geometry
from depthfix.evaluator.options import EvaluateOptions
from depthfix.evaluator.result import Result
from depthfix.forkhalf import fork_half

if TYPE_CHECKING:
    from depthfix.evaluator.sequences import FrameOutcome

__all__ = ["FramePlanes", "PendingPlanes", "per_frame_planes"]

_Figures = tuple[dict[str, dict[str, Any]], dict[str, Any]]


class FramePlanes:
    """What every frame's DQT and absolute figures share under one pose; calling it measures one frame.

    Parameters
    ----------
    stack : FrameStack
        The evaluated frames' depth.
    result : Result
        The temporal-median frame's (its ``metrology``: the colour pose, its
        covariance and the rendered fixture), which must have a colour pose.
    bundle : Bundle
    options : EvaluateOptions
    """

    def __init__(self, stack: FrameStack, result: Result, bundle: Bundle, options: EvaluateOptions) -> None:
        met = result.metrology
        assert met is not None and met.colour_pose is not None and met.rendered is not None
        intr, tol, pose = stack.first.intrinsics, options.tolerances, met.colour_pose
        self._stack, self._intr, self._tol, self._pose, self._bundle = stack, intr, tol, pose, bundle
        self._pixels = {}
        for reg in dqt_regions(bundle, pose, intr, rendered=met.rendered, tolerances=tol):
            vv, uu = reg.pixels()
            uv = np.column_stack((uu, vv))
            self._pixels[reg.name] = (uv, vv, uu, reg.ground_truth_mm(pose, intr), intr.rays(uv.astype(float)))
        self._geometry = range_geometry(intr, bundle, pose, met.rendered)  # one pose for every frame
        self._covariance = met.absolute.pose_covariance if met.absolute is not None else None
        self._depth: np.ndarray | None = None  # one image for all frames (of this process): only its rectangle changes

    def __call__(self, index: int) -> _Figures:
        """Frame ``index``'s ``(dqt, absolute)`` figures, as ``FrameOutcome.metrics`` holds them."""
        intr, tol = self._intr, self._tol
        depth = self._depth = self._stack.full_depth(index, out=self._depth)
        dqt = {}
        for name, (uv, vv, uu, gt, rays) in self._pixels.items():
            plane = dqt_plane_metrics(uv, depth[vv, uu], intr, region=name, ground_truth_mm=gt, rays=rays,
                                      baseline_mm=intr.baseline_mm, focal_px=intr.stereo_focal_px, tolerances=tol)
            dqt[name] = {k: v for k, v in plane.to_json().items() if isinstance(v, int | float) or v is None}
        a = absolute_accuracy(depth, intr, self._bundle, self._pose, pose_covariance=self._covariance,
                              tolerances=tol, geometry=self._geometry).to_json()
        absolute = {k: v for k, v in a.items() if k != "pose" and (isinstance(v, int | float) or v is None)}
        return dqt, absolute


class PendingPlanes:
    """The frames' figures being measured (:func:`per_frame_planes`): :meth:`finish` them, or :meth:`close`."""

    def __init__(self, outcomes: list[FrameOutcome], planes: FramePlanes | None) -> None:
        self._outcomes = outcomes
        self._ok = [o for o in outcomes if o.ok] if planes is not None else []
        self._half = fork_half(planes, [o.index for o in self._ok]) if planes is not None else None

    def finish(self) -> list[FrameOutcome]:
        """The outcomes, each evaluated one with ``metrics["dqt"]`` and ``metrics["absolute"]``."""
        if self._half is None:
            return self._outcomes
        figures = dict(zip((o.index for o in self._ok), self._half.results(), strict=True))
        return [replace(o, metrics={**o.metrics, "dqt": figures[o.index][0], "absolute": figures[o.index][1]})
                if o.ok else o for o in self._outcomes]

    def close(self) -> None:
        """Stop the child if it still runs (after :meth:`finish`, or instead of it when something raised)."""
        if self._half is not None:
            self._half.close()


def per_frame_planes(stack: FrameStack, outcomes: list[FrameOutcome], result: Result, bundle: Bundle,
                     options: EvaluateOptions) -> PendingPlanes:
    """Start measuring each evaluated frame's DQT and absolute figures under the median frame's colour pose.

    The second half of the frames is measured in a child forked here (before the caller starts other
    threads: see :func:`~depthfix.forkhalf.fork_half`), the first half by :meth:`PendingPlanes.finish`.
    Without a colour pose the outcomes are kept as they are.

    Parameters
    ----------
    stack : FrameStack
    outcomes : list of FrameOutcome
        Every frame's, in order.
    result : Result
        The temporal-median frame's.
    bundle : Bundle
    options : EvaluateOptions

    Returns
    -------
    PendingPlanes
    """
    met = result.metrology
    if met is None or met.colour_pose is None or met.rendered is None:
        return PendingPlanes(outcomes, None)
    return PendingPlanes(outcomes, FramePlanes(stack, result, bundle, options))
