"""Lens distortion models: the map between ideal and observed normalised image coordinates.

A camera sees the point ``(X, Y, Z)`` (camera frame, mm) at the ideal
normalised coordinates ``x = X / Z``, ``y = Y / Z``; its lens moves them to the
observed (distorted) ``(xd, yd)``, and the pixel is ``u = fx xd + ppx``,
``v = fy yd + ppy``. A :class:`LensModel` is that map, :meth:`LensModel.distort`
(ideal to observed, used to project) and its inverse :meth:`LensModel.undistort`
(observed to ideal, used to deproject and to cast rays). Every model is one
entry of :data:`LENS_MODELS`, found by name with :func:`find_lens_model`; an
unknown name is an error, never a silent fallback.

The models and their definitions:

``none``
    The pinhole camera (all coefficients zero).
``brown_conrady`` (also ``plumb_bob``, ``rational_polynomial``)
    OpenCV's pinhole distortion (``cv2.projectPoints``), 5 coefficients
    ``k1, k2, p1, p2, k3`` or 8, adding the rational denominator ``k4, k5,
    k6``: ``xd = x R + 2 p1 x y + p2 (r2 + 2 x**2)``,
    ``yd = y R + p1 (r2 + 2 y**2) + 2 p2 x y``, ``R = (1 + k1 r2 + k2 r2**2 +
    k3 r2**3) / (1 + k4 r2 + k5 r2**2 + k6 r2**3)``. librealsense's
    ``brown_conrady`` is the 5-coefficient form.
``inverse_brown_conrady``, ``modified_brown_conrady``
    librealsense's definition (``rs2_project_point_to_pixel`` and
    ``rs2_deproject_pixel_to_point`` in ``src/rs.cpp``, since librealsense
    commit 90fa2ed, March 2021): the radial factor
    ``f = 1 + k1 r2 + k2 r2**2 + k3 r2**3`` is applied first, ``xf = x f``,
    ``yf = y f``, and the tangential terms are evaluated at the radially
    distorted point but with the ideal ``r2``:
    ``xd = xf + 2 p1 xf yf + p2 (r2 + 2 xf**2)``,
    ``yd = yf + 2 p2 xf yf + p1 (r2 + 2 yf**2)``. librealsense projects both
    models with this map and deprojects ``inverse_brown_conrady`` with its
    iterative inverse (for ``modified_brown_conrady`` its deprojection
    asserts, so here it gets the same inverse). Before that commit
    librealsense deprojected ``inverse_brown_conrady`` with the closed-form
    Brown-Conrady map and could not project it; data processed by those
    versions follows that older definition, not this one.
``kannala_brandt4`` (also ``equidistant``, ``fisheye``)
    The equidistant fisheye of Kannala and Brandt, OpenCV's ``cv2.fisheye``
    and librealsense's ``kannala_brandt4``: ``theta = atan(r)``,
    ``theta_d = theta (1 + k1 theta**2 + k2 theta**4 + k3 theta**6 +
    k4 theta**8)``, ``(xd, yd) = (theta_d / r) (x, y)``; 4 coefficients (a
    fifth, as librealsense pads them, must be 0).

Inverses are solved by Newton's method to ``_SOLVE_TOL`` (1e-12 in
normalised units, about 1e-9 px), not by a fixed number of iterations.
Where a model has no inverse (past the radius where its polynomial folds
back, or a fisheye angle of 90 degrees or more) the result is NaN, and
:meth:`LensModel.distort` returns NaN for ideal points past the fold, so a
point outside the model's domain never lands on a pixel.

>>> bc = find_lens_model("plumb_bob")
>>> bc.name
'brown_conrady'
>>> c = (0.1, -0.05, 0.001, -0.002, 0.01)
>>> xd, yd = bc.distort(c, np.array([0.3]), np.array([-0.2]))
>>> x, y = bc.undistort(c, xd, yd)
>>> [round(float(x[0]), 12), round(float(y[0]), 12)]
[0.3, -0.2]
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from depthfix.errors import DepthfixError

__all__ = ["LENS_MODELS", "LensModel", "find_lens_model", "lens_model_names"]

_SOLVE_TOL = 1e-12  # residual of an inverse, normalised image units
_MAX_ITER = 50
_FD_STEP = 1e-7  # central-difference step of the Jacobian, normalised units

Map = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def _brown_conrady(c: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k1, k2, p1, p2, k3 = c[:5]
    k4, k5, k6 = c[5:8] if len(c) == 8 else (0.0, 0.0, 0.0)
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xy = x * y
    return x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy


def _realsense_brown_conrady(c: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k1, k2, p1, p2, k3 = c[:5]
    r2 = x * x + y * y
    f = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xf, yf = x * f, y * f
    return xf + 2 * p1 * xf * yf + p2 * (r2 + 2 * xf * xf), yf + 2 * p2 * xf * yf + p1 * (r2 + 2 * yf * yf)


def _theta_d(c: np.ndarray, theta: np.ndarray) -> np.ndarray:
    t2 = theta * theta
    return theta * (1 + t2 * (c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3]))))


def _kannala_brandt(c: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.hypot(x, y)
    theta = np.arctan(r)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(r > 1e-12, _theta_d(c, theta) / r, 1.0)
    return x * scale, y * scale


def _jacobian(fn: Map, c: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    h = _FD_STEP
    xp, yp = fn(c, x + h, y)
    xm, ym = fn(c, x - h, y)
    a, cc = (xp - xm) / (2 * h), (yp - ym) / (2 * h)
    xp, yp = fn(c, x, y + h)
    xm, ym = fn(c, x, y - h)
    b, d = (xp - xm) / (2 * h), (yp - ym) / (2 * h)
    return a, b, cc, d


def _folded(fn: Map, c: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Where the map is not locally invertible (Jacobian determinant <= 0)."""
    a, b, cc, d = _jacobian(fn, c, x, y)
    return ~(a * d - b * cc > 0)


def _newton_inverse(fn: Map, c: np.ndarray, xd: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``fn(c, x, y) = (xd, yd)`` by damped Newton; NaN where it does not converge."""
    x, y = xd.astype(float).copy(), yd.astype(float).copy()
    todo = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    done = np.zeros(x.shape, dtype=bool)
    for _ in range(_MAX_ITER):
        if len(todo) == 0:
            break
        xi, yi = x[todo], y[todo]
        fx, fy = fn(c, xi, yi)
        ex, ey = fx - xd[todo], fy - yd[todo]
        err = np.hypot(ex, ey)
        conv = err < _SOLVE_TOL
        done[todo[conv]] = True
        keep = ~conv & np.isfinite(err)
        todo, xi, yi, ex, ey, err = todo[keep], xi[keep], yi[keep], ex[keep], ey[keep], err[keep]
        a, b, cc, d = _jacobian(fn, c, xi, yi)
        det = a * d - b * cc
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = (d * ex - b * ey) / det
            sy = (-cc * ex + a * ey) / det
        step = np.ones(len(todo))
        for _half in range(8):  # backtrack while the residual grows
            nx, ny = xi - step * sx, yi - step * sy
            gx, gy = fn(c, nx, ny)
            worse = ~(np.hypot(gx - xd[todo], gy - yd[todo]) < err)
            if not worse.any():
                break
            step = np.where(worse, step / 2, step)
        x[todo], y[todo] = xi - step * sx, yi - step * sy
    ok = done.copy()
    ok[done] = ~_folded(fn, c, x[done], y[done])
    return np.where(ok, x, np.nan), np.where(ok, y, np.nan)


def _kannala_brandt_inverse(c: np.ndarray, xd: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rd = np.hypot(xd, yd)
    theta = rd.astype(float).copy()
    done = rd < _SOLVE_TOL
    for _ in range(_MAX_ITER):
        t2 = theta * theta
        f = _theta_d(c, theta) - rd
        df = 1 + t2 * (3 * c[0] + t2 * (5 * c[1] + t2 * (7 * c[2] + 9 * t2 * c[3])))
        done |= np.abs(f) < _SOLVE_TOL
        if done.all():
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            theta = np.where(done, theta, theta - f / df)
    t2 = theta * theta
    slope = 1 + t2 * (3 * c[0] + t2 * (5 * c[1] + t2 * (7 * c[2] + 9 * t2 * c[3])))
    ok = done & np.isfinite(theta) & (theta >= 0) & (theta < np.pi / 2) & (slope > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(rd > _SOLVE_TOL, np.tan(theta) / rd, 1.0)
    return np.where(ok, xd * scale, np.nan), np.where(ok, yd * scale, np.nan)


def _identity(c: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return x, y


@dataclass(frozen=True)
class LensModel:
    """One distortion model.

    Attributes
    ----------
    name : str
        The canonical name (pyrealsense2's where it has one).
    aliases : tuple of str
        Other names accepted for it (ROS ``camera_info`` names).
    coefficient_counts : tuple of int
        How many coefficients it takes (first is the canonical count).
    summary : str
        One line for messages and tables.
    opencv_pinhole : bool
        Its coefficients are an OpenCV pinhole distortion vector
        (``cv2.projectPoints``, ``cv2.solvePnP``).
    pinhole_at_zero : bool
        All-zero coefficients make it a pinhole (False for Kannala-Brandt,
        whose zero-coefficient projection is equidistant).
    """

    name: str
    aliases: tuple[str, ...]
    coefficient_counts: tuple[int, ...]
    summary: str
    opencv_pinhole: bool
    _forward: Map
    _inverse: Map | None = None
    pinhole_at_zero: bool = True

    @property
    def is_identity(self) -> bool:
        """The model moves nothing (``none``)."""
        return self._forward is _identity

    def distort(self, coeffs: tuple[float, ...] | np.ndarray, x: np.ndarray,
                y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ideal normalised coordinates to observed ones.

        Parameters
        ----------
        coeffs : sequence of float
        x, y : (n,) float
            Ideal ``X / Z``, ``Y / Z``.

        Returns
        -------
        xd, yd : (n,) float
            Observed normalised coordinates; NaN past the fold of the model.
        """
        c = np.asarray(coeffs, dtype=float)
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if self.is_identity:
            return x, y
        xd, yd = self._forward(c, x, y)
        bad = _folded(self._forward, c, x, y)
        return np.where(bad, np.nan, xd), np.where(bad, np.nan, yd)

    def undistort(self, coeffs: tuple[float, ...] | np.ndarray, xd: np.ndarray,
                  yd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Observed normalised coordinates to ideal ones (the inverse of :meth:`distort`).

        Parameters
        ----------
        coeffs : sequence of float
        xd, yd : (n,) float
            Observed normalised coordinates, ``((u - ppx) / fx, (v - ppy) / fy)``.

        Returns
        -------
        x, y : (n,) float
            Ideal ``X / Z``, ``Y / Z``; NaN where the model has no inverse.
        """
        c = np.asarray(coeffs, dtype=float)
        xd, yd = np.asarray(xd, dtype=float), np.asarray(yd, dtype=float)
        if self.is_identity:
            return xd, yd
        if self._inverse is not None:
            return self._inverse(c, xd, yd)
        return _newton_inverse(self._forward, c, xd, yd)


LENS_MODELS: dict[str, LensModel] = {m.name: m for m in (
    LensModel("none", ("", "pinhole"), (5,), "no distortion (pinhole)", True, _identity),
    LensModel("brown_conrady", ("plumb_bob", "rational_polynomial"), (5, 8),
              "OpenCV pinhole distortion: k1, k2, p1, p2, k3 [, k4, k5, k6]", True, _brown_conrady),
    LensModel("inverse_brown_conrady", (), (5,),
              "librealsense's inverse Brown-Conrady: k1, k2, p1, p2, k3", False, _realsense_brown_conrady),
    LensModel("modified_brown_conrady", (), (5,),
              "librealsense's modified Brown-Conrady: k1, k2, p1, p2, k3", False, _realsense_brown_conrady),
    LensModel("kannala_brandt4", ("equidistant", "fisheye"), (4, 5),
              "Kannala-Brandt equidistant fisheye (cv2.fisheye): k1, k2, k3, k4", False, _kannala_brandt,
              _kannala_brandt_inverse, pinhole_at_zero=False),
)}
_BY_ALIAS = {alias: m for m in LENS_MODELS.values() for alias in (m.name, *m.aliases)}


def lens_model_names() -> tuple[str, ...]:
    """The canonical names of the supported models."""
    return tuple(LENS_MODELS)


def find_lens_model(name: str) -> LensModel:
    """The model of a name (canonical or alias, case-insensitive).

    Raises
    ------
    DepthfixError
        For a name that is not a supported model, listing the supported ones.
    """
    if not isinstance(name, str):
        raise DepthfixError(f"lens model {name!r} must be a name", hint=f"supported: {', '.join(LENS_MODELS)}")
    model = _BY_ALIAS.get(name.strip().lower().replace("-", "_").replace(" ", "_"))
    if model is None:
        raise DepthfixError(f"unknown lens distortion model {name!r}",
                            hint=f"supported: {', '.join(LENS_MODELS)} (and the aliases "
                                 f"{', '.join(a for m in LENS_MODELS.values() for a in m.aliases if a)})")
    return model
