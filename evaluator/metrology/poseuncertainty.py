"""The colour-only pose's own uncertainty, and how it moves a pixel's true range.

Covariance
    The PnP pose (:func:`~depthfix.evaluator.registration.pnp_pose`) is the
    least-squares optimum of the corners' reprojection in pinhole pixels, so
    to first order (Gauss-Newton at the optimum) its covariance is
    ``C = sigma^2 (J^T J)^-1``. ``J`` (2 n x 6) is the derivative of the
    corners' projections ``u = fx x / z + cx``, ``v = fy y / z + cy`` with
    respect to a small motion of the fixture in the camera frame,
    ``theta = (omega, tau)``: ``p -> p + omega x p + tau`` (omega in rad,
    tau in mm). ``sigma`` is the corner error per image coordinate, px.

The floor on ``sigma``
    The residuals give ``s^2 = sum r^2 / (2 n - 6)``, but they only see the
    part of the corner error that no pose can explain: an error that looks
    like a pose (every square a little small, the edges of one side shifted
    the same way by blur or by the print) leaves no residual and moves the
    pose all the same. So ``sigma = max(s, floor)``, with the floor
    ``Tolerances.pnp_corner_floor_px`` (0.1 px). That is what corner
    detection can be on real images: depthfix's edge refinement
    (:mod:`depthfix.evaluator.markers`) leaves 0.006 px on an ideal
    area-sampled render because it assumes a symmetric step, and a real edge
    is not one (gamma, demosaicing and sharpening make it asymmetric; the
    sticker's printed edge is ragged by 30 to 50 micrometres, 0.05 to 0.08 px
    at 600 mm where a mm is 1.5 px); OpenCV's own subpixel corners are biased by 0.26 to 0.5 px. A
    noise-free render of depthfix's own simulator has 0.04 px of residual.
    The floor is taken as independent per corner coordinate: for the 16
    corners of the vertical cylinders at 600 mm it gives 0.24 deg of
    rotation facing, the size of the colour-pose errors that independent
    renders showed (about 0.3 deg, issue 17).

Range Jacobian
    A pixel whose ray (unit direction ``d``) meets a face of normal ``n`` at
    ``p`` (camera frame) has, to first order under the motion ``theta``,
    ``dr = n . (omega x p + tau) / (n . d) = ((p x n) . omega + n . tau) / (n . d)``
    (the ray is fixed, the face moves; exact while the pixel stays on its
    face). :func:`range_jacobian` gives these rows; the figures of
    :mod:`depthfix.evaluator.metrology.absolute` are recomputed with the true ranges
    moved one standard deviation along each principal axis of ``C``
    (:meth:`PoseCovariance.steps`), which carries the pose's uncertainty
    through the median and the fit as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthfix.bundle import Bundle
from depthfix.camera import Intrinsics
from depthfix.evaluator.markers import Detection
from depthfix.evaluator.registration import MarkerCorners, pnp_correspondences
from depthfix.pose import Pose
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = ["PoseCovariance", "pnp_covariance", "projection_jacobian", "range_jacobian"]

_POSE_DOF = 6
_MAX_GRAZING = 0.05
"""Smallest ``|n . d|`` a range row is computed with (a ray within 3 deg of its face would move without bound)."""


@dataclass(frozen=True, eq=False)
class PoseCovariance:
    """The covariance of a colour-only pose (see the module docstring).

    Attributes
    ----------
    covariance : (6, 6) float
        Of ``(omega_x, omega_y, omega_z, tau_x, tau_y, tau_z)``: rad and mm,
        a motion of the fixture in the camera frame.
    sigma_px : float, px
        The corner error per coordinate used: ``max(residual_sigma_px, floor_px)``.
    residual_sigma_px : float or None, px
        From the residuals, ``sqrt(sum r^2 / (2 n - 6))``; ``None`` with fewer than 4 corners.
    floor_px : float, px
    corners : int
    """

    covariance: np.ndarray
    sigma_px: float
    residual_sigma_px: float | None
    floor_px: float
    corners: int

    @property
    def rotation_sd_deg(self) -> float:
        """The largest standard deviation of the rotation, about any axis, degrees."""
        return math.degrees(math.sqrt(max(float(np.linalg.eigvalsh(self.covariance[:3, :3])[-1]), 0.0)))

    @property
    def translation_sd_mm(self) -> float:
        """The largest standard deviation of the translation, along any axis, mm."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self.covariance[3:, 3:])[-1]), 0.0))

    def steps(self) -> np.ndarray:
        """(6, 6) float: columns ``sqrt(lambda_k) v_k``, one standard deviation along each principal axis.

        ``C = S S^T`` for ``S = steps()``, so a linear function ``g . theta``
        has variance ``sum_k (g . S[:, k])^2``.
        """
        lam, vec = np.linalg.eigh(self.covariance)
        return vec * np.sqrt(np.maximum(lam, 0.0))

    def to_json(self) -> dict[str, Any]:
        """The ``metrics.absolute.pose_uncertainty`` object."""
        return {"sigma_px": self.sigma_px, "residual_sigma_px": self.residual_sigma_px, "floor_px": self.floor_px,
                "corners": self.corners, "rotation_sd_deg": self.rotation_sd_deg,
                "translation_sd_mm": self.translation_sd_mm, "covariance": self.covariance.tolist()}


def projection_jacobian(points_mm: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Derivative of the pinhole projection of camera-frame points under a small motion ``(omega, tau)``.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        Camera frame, ``z > 0``.
    intrinsics : Intrinsics
        ``fx`` and ``fy`` are used.

    Returns
    -------
    (2 n, 6) float
        Rows ``u_0, v_0, u_1, v_1...``, px per rad and px per mm.
    """
    p = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    zero = np.zeros_like(z)
    dproj = np.stack([np.stack([intrinsics.fx / z, zero, -intrinsics.fx * x / z**2], axis=1),
                      np.stack([zero, intrinsics.fy / z, -intrinsics.fy * y / z**2], axis=1)], axis=1)  # (n, 2, 3)
    skew = np.zeros((len(p), 3, 3))  # d(omega x p)/d omega = -[p]x
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = z, -y, x
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = -z, y, -x
    dp = np.concatenate([skew, np.broadcast_to(np.eye(3), (len(p), 3, 3))], axis=2)  # (n, 3, 6)
    return np.einsum("nij,njk->nik", dproj, dp).reshape(-1, _POSE_DOF)


def pnp_covariance(detection: Detection, bundle: Bundle, intrinsics: Intrinsics, pose: Pose, *,
                   marker_corners: MarkerCorners | None = None,
                   tolerances: Tolerances = DEFAULT_TOLERANCES) -> PoseCovariance:
    """The covariance of the PnP pose of ``detection``, from its corner residuals with a floor.

    Parameters
    ----------
    detection : Detection
        The corners the pose was fitted to.
    bundle : Bundle
    intrinsics : Intrinsics
        The colour camera's.
    pose : Pose
        The PnP pose (:func:`~depthfix.evaluator.registration.pnp_pose`).
    marker_corners : mapping, optional
        As given to ``pnp_pose``.
    tolerances : Tolerances
        ``pnp_corner_floor_px``.

    Returns
    -------
    PoseCovariance

    Examples
    --------
    The closed form for one parameter: a point at depth ``z`` moved along x
    by ``tau_x`` moves ``fx tau_x / z`` px, so ``n`` such points give
    ``sd(tau_x) = sigma z / (fx sqrt(n))`` when the other parameters are
    held (the first row of ``J^T J``):

    >>> import numpy as np
    >>> from depthfix.camera import Intrinsics
    >>> k = Intrinsics(width=640, height=480, fx=600.0, fy=600.0, ppx=320.0, ppy=240.0)
    >>> j = projection_jacobian(np.array([[0.0, 0.0, 600.0]] * 4), k)
    >>> float(0.1 / np.sqrt((j[:, 3] ** 2).sum()))  # sigma 0.1 px, z 600 mm, fx 600 px, 4 points
    0.05
    """
    model, pix = pnp_correspondences(detection, bundle, marker_corners=marker_corners)
    cam = pose.to_camera(model)
    proj = cam[:, :2] / cam[:, 2:3] * [intrinsics.fx, intrinsics.fy] + [intrinsics.ppx, intrinsics.ppy]
    residual = intrinsics.undistort(pix) - proj  # PnP fits pinhole pixels
    dof = 2 * len(model) - _POSE_DOF
    s = math.sqrt(float(np.sum(residual**2)) / dof) if dof > 0 else None
    floor = float(tolerances.pnp_corner_floor_px)
    sigma = max(s, floor) if s is not None else floor
    j = projection_jacobian(cam, intrinsics)
    cov = sigma**2 * np.linalg.pinv(j.T @ j)
    return PoseCovariance(covariance=(cov + cov.T) / 2, sigma_px=sigma, residual_sigma_px=s, floor_px=floor,
                          corners=len(model))


def range_jacobian(points_mm: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """How each pixel's true range moves under a small motion ``(omega, tau)`` of the fixture.

    Parameters
    ----------
    points_mm : (n, 3) float, mm
        Where each pixel's ray meets the fixture, camera frame (the ray from the origin through it).
    normals : (n, 3) float
        The unit normal of the face met there, camera frame.

    Returns
    -------
    (n, 6) float
        ``d r / d (omega, tau)``, mm per rad and mm per mm; rays within 3 deg of
        their face are computed at ``|n . d| = 0.05``.

    >>> import numpy as np
    >>> row = range_jacobian(np.array([[0.0, 0.0, 600.0]]), np.array([[0.0, 0.0, -1.0]]))
    >>> (row.round(6) + 0.0).tolist()  # a face-on plane: only tau_z moves the range, one to one
    [[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]
    """
    p = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    d = p / np.linalg.norm(p, axis=1, keepdims=True)
    nd = np.einsum("ij,ij->i", n, d)
    nd = np.where(np.abs(nd) < _MAX_GRAZING, np.copysign(_MAX_GRAZING, nd), nd)
    return np.concatenate([np.cross(p, n), n], axis=1) / nd[:, None]
