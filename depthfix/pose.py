"""Rigid poses and the ``truth.json`` record of synthetic captures.

A :class:`Pose` maps the fixture frame to the camera frame,
``p_camera = R_camera_from_fixture @ p_fixture + t_camera_from_fixture_mm``.
The simulator writes the true pose of every synthetic capture into
``truth.json`` (a :class:`Truth`); the evaluator reads it back to report its
registration's error against it.

>>> import numpy as np
>>> pose = Pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 616.35]))
>>> pose.to_camera(np.array([[0.0, 0.0, 6.35]])).round(3).tolist()
[[0.0, 0.0, 610.0]]
>>> round(pose.distance_mm([0.0, 0.0, 6.35]), 3)
610.0
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.errors import DepthfixError
from depthfix.jsonio import read_object

__all__ = ["TRUTH_SCHEMA_KEYS", "Pose", "Truth", "read_truth"]

TRUTH_SCHEMA_KEYS = ("R_camera_from_fixture", "t_camera_from_fixture_mm")
"""The keys of ``truth.json`` that hold the pose."""

_ORTHONORMAL_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid pose ``p_camera = R_camera_from_fixture @ p_fixture + t_camera_from_fixture_mm``.

    Attributes
    ----------
    R_camera_from_fixture : (3, 3) float
        A rotation (orthonormal, determinant +1).
    t_camera_from_fixture_mm : (3,) float, mm
    """

    R_camera_from_fixture: np.ndarray
    t_camera_from_fixture_mm: np.ndarray

    def __post_init__(self) -> None:
        R = np.asarray(self.R_camera_from_fixture, dtype=float)
        t = np.asarray(self.t_camera_from_fixture_mm, dtype=float)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"a pose needs a (3, 3) R and a (3,) t, got {R.shape} and {t.shape}")
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise ValueError("a pose must be finite")
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "R_camera_from_fixture", R)
        object.__setattr__(self, "t_camera_from_fixture_mm", t)

    @classmethod
    def identity(cls) -> Pose:
        """The pose that maps every point to itself."""
        return cls(np.eye(3), np.zeros(3))

    def to_camera(self, points_fixture_mm: np.ndarray) -> np.ndarray:
        """(n, 3) fixture-frame points, mm -> (n, 3) camera-frame points, mm."""
        return np.asarray(points_fixture_mm, float) @ self.R_camera_from_fixture.T + self.t_camera_from_fixture_mm

    def to_fixture(self, points_camera_mm: np.ndarray) -> np.ndarray:
        """(n, 3) camera-frame points, mm -> (n, 3) fixture-frame points, mm."""
        return (np.asarray(points_camera_mm, float) - self.t_camera_from_fixture_mm) @ self.R_camera_from_fixture

    def inverse(self) -> Pose:
        """The pose that maps camera-frame points into the fixture frame."""
        R = self.R_camera_from_fixture.T
        return Pose(R, -R @ self.t_camera_from_fixture_mm)

    @property
    def camera_center_mm(self) -> np.ndarray:
        """(3,) float, mm: the camera centre in the fixture frame."""
        return -self.R_camera_from_fixture.T @ self.t_camera_from_fixture_mm

    @property
    def view_direction(self) -> np.ndarray:
        """(3,) float: the optical axis (camera +z) in the fixture frame."""
        return self.R_camera_from_fixture.T @ np.array([0.0, 0.0, 1.0])

    def distance_mm(self, target_mm: np.ndarray | list[float] | None = None) -> float:
        """Distance from the camera centre to ``target_mm`` (default: the fixture origin), mm."""
        target = np.zeros(3) if target_mm is None else np.asarray(target_mm, float)
        return float(np.linalg.norm(self.camera_center_mm - target))

    def viewing_angle_deg(self, target_mm: np.ndarray | list[float] | None = None) -> float:
        """Angle between the fixture's +z and the line from ``target_mm`` to the camera, degrees."""
        target = np.zeros(3) if target_mm is None else np.asarray(target_mm, float)
        d = self.camera_center_mm - target
        return float(np.degrees(np.arccos(np.clip(d[2] / np.linalg.norm(d), -1.0, 1.0))))

    def error_to(self, other: Pose) -> tuple[float, float]:
        """Translation (mm) and rotation (degrees) differences to another pose."""
        dt = float(np.linalg.norm(self.t_camera_from_fixture_mm - other.t_camera_from_fixture_mm))
        dr = self.R_camera_from_fixture @ other.R_camera_from_fixture.T
        ang = math.degrees(math.acos(float(np.clip((np.trace(dr) - 1.0) / 2.0, -1.0, 1.0))))
        return dt, ang

    def to_json(self) -> dict[str, Any]:
        """JSON form (the ``truth.json`` key names)."""
        return {"R_camera_from_fixture": self.R_camera_from_fixture.tolist(),
                "t_camera_from_fixture_mm": self.t_camera_from_fixture_mm.tolist()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any], source: str = "pose") -> Pose:
        """Read the ``truth.json`` keys, refusing a malformed pose.

        Parameters
        ----------
        data : mapping
            With ``R_camera_from_fixture`` (3x3) and ``t_camera_from_fixture_mm`` (3).
        source : str
            Named in the error message (a file path).

        Raises
        ------
        DepthfixError
            A missing key, a wrongly shaped or non-numeric value, or an R that is
            not a rotation.
        """
        missing = [k for k in TRUTH_SCHEMA_KEYS if k not in data]
        if missing:
            raise DepthfixError(f"{source} lacks {', '.join(missing)}")
        try:
            R = np.asarray(data["R_camera_from_fixture"], dtype=float)
            t = np.asarray(data["t_camera_from_fixture_mm"], dtype=float)
        except (TypeError, ValueError):
            raise DepthfixError(f"{source}: R_camera_from_fixture and t_camera_from_fixture_mm must be numbers",
                                hint="R is a 3x3 list of lists, t a list of 3 numbers in mm") from None
        if R.shape != (3, 3) or t.shape != (3,):
            raise DepthfixError(f"{source}: R_camera_from_fixture must be 3x3 and t_camera_from_fixture_mm 3 "
                                f"numbers, got shapes {R.shape} and {t.shape}")
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise DepthfixError(f"{source}: the pose holds NaN or infinite values")
        if (np.abs(R @ R.T - np.eye(3)).max() > _ORTHONORMAL_TOL or np.linalg.det(R) < 0):
            raise DepthfixError(f"{source}: R_camera_from_fixture is not a rotation (orthonormal, det +1)")
        return cls(R, t)


@dataclass(frozen=True, eq=False)
class Truth:
    """What a synthetic capture's ``truth.json`` records.

    Attributes
    ----------
    pose : Pose
        The true camera pose.
    record : dict
        Everything else: ``camera``, ``noise`` (the model and its parameters),
        ``seed``, ``placement``, ``depth_scale``, ``bundle`` and ``simulator``.
    """

    pose: Pose
    record: Mapping[str, Any] = field(default_factory=dict)

    @property
    def seed(self) -> int | None:
        """The seed the capture was rendered with."""
        seed = self.record.get("seed")
        return int(seed) if isinstance(seed, int) else None

    def to_json(self) -> dict[str, Any]:
        """The ``truth.json`` form: the pose keys beside the record."""
        return {**dict(self.record), **self.pose.to_json()}

    @classmethod
    def from_json(cls, data: Any, source: str = "truth.json") -> Truth:
        """Read a ``truth.json`` object (see :meth:`Pose.from_json` for the errors)."""
        if not isinstance(data, Mapping):
            raise DepthfixError(f"{source} must hold a JSON object")
        record = {k: v for k, v in data.items() if k not in TRUTH_SCHEMA_KEYS}
        return cls(Pose.from_json(data, source), record)


def read_truth(path: str | Path) -> Truth:
    """Read a ``truth.json`` file.

    Raises
    ------
    DepthfixError
        An unreadable file or a malformed pose.
    """
    path = Path(path)
    return Truth.from_json(read_object(path, "truth"), str(path))
