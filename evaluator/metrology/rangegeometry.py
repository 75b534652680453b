"""The pixels that absolute accuracy compares under one pose, and what of them depth does not enter.

Under the colour-only pose the reference mesh is ray-cast through every pixel
(:func:`depthfix.raycast.render_depth`); the pixels whose ray hits a pattern
feature or a marker sticker are the candidates of
:func:`~depthfix.evaluator.metrology.absolute.absolute_accuracy`, each with its
unit ray, its true range and the range's derivative under the pose
(:func:`~depthfix.evaluator.metrology.poseuncertainty.range_jacobian`). None
of it depends on the depth: a sequence's frames, which share one colour pose,
share one :class:`RangeGeometry`, and each frame only picks the candidates
that have depth.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.evaluator.metrology.poseuncertainty import range_jacobian
from depthfix.pose import Pose
from depthfix.raycast import hit_window, render_depth

__all__ = ["RangeGeometry", "range_geometry"]


@dataclass(frozen=True, eq=False)
class RangeGeometry:
    """The pattern and sticker pixels under one pose: what absolute accuracy needs that depth does not enter.

    A sequence's frames share one colour pose: :func:`range_geometry` once, then each frame's
    ``absolute_accuracy(..., geometry=)``.

    Attributes
    ----------
    window : (v0, v1, u0, u1) int
        The rectangle that holds every hit.
    vv, uu : (m,) int
        The pixels whose ray hits a feature or a sticker, inside the window, row-major.
    faces : (m,) int
        The face each one's ray hits.
    units : (m, 3) float
        Their unit ray directions, camera frame.
    length : (m,) float
        The length of their ray ``(x, y, 1)``.
    true_range_mm : (m,) float, mm
    pattern, sticker : (m,) bool
        On a pattern feature; on a marker sticker.
    normals : (m, 3) float
        The faces' unit normals, camera frame.
    """

    window: tuple[int, int, int, int]
    vv: np.ndarray
    uu: np.ndarray
    faces: np.ndarray
    units: np.ndarray
    length: np.ndarray
    true_range_mm: np.ndarray
    pattern: np.ndarray
    sticker: np.ndarray
    normals: np.ndarray

    @functools.cached_property
    def jacobian(self) -> np.ndarray:
        """(m, 6) float: each true range's derivative under the pose (:func:`range_jacobian`)."""
        return range_jacobian(self.units * self.true_range_mm[:, None], self.normals)


def range_geometry(intrinsics: Intrinsics, bundle: Bundle, pose: Pose,
                   rendered: tuple[np.ndarray, np.ndarray] | None = None) -> RangeGeometry:
    """The candidates of :func:`~depthfix.evaluator.metrology.absolute.absolute_accuracy` under ``pose``.

    Parameters
    ----------
    intrinsics : Intrinsics
    bundle : Bundle
    pose : Pose
    rendered : ((h, w) float, (h, w) int), optional
        ``depthfix.raycast.render_depth(bundle.mesh, intrinsics, pose)``, when
        the caller has it already; rendered here otherwise.

    Returns
    -------
    RangeGeometry
    """
    true_z, face = rendered if rendered is not None else render_depth(bundle.mesh, intrinsics, pose)
    # only the rectangle that holds every hit can hold a candidate (row-major order, as over the image)
    v0, v1, u0, u1 = hit_window(face)
    face, true_z = face[v0:v1, u0:u1], true_z[v0:v1, u0:u1]
    hit = face >= 0
    labels = np.full(face.shape, -1, dtype=np.int64)
    labels[hit] = bundle.face_labels[face[hit]]
    stickers = [v for k, v in bundle.parts.items() if k.startswith("marker-")]
    on_pattern = np.isin(labels, bundle.feature_face_labels)
    on_sticker = np.isin(labels, stickers)
    vv, uu = np.nonzero(on_pattern | on_sticker)
    rays = intrinsics.rays(np.column_stack((uu + u0, vv + v0)).astype(float))
    length = np.linalg.norm(rays, axis=1)
    faces = face[vv, uu]
    normals = np.asarray(bundle.mesh.face_normals)[faces] @ pose.R_camera_from_fixture.T
    return RangeGeometry((v0, v1, u0, u1), vv, uu, faces, rays / length[:, None], length, true_z[vv, uu] * length,
                         on_pattern[vv, uu], on_sticker[vv, uu], normals)
