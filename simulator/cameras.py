"""Camera presets and camera JSON files.

A simulated camera is a stereo pair with an output frame. The output frame is
the colour frame that depth is aligned to (what the capture's ``color.png``,
``depth.png`` and ``intrinsics.json`` describe). The left imager of the stereo
pair sits at ``left_imager_mm`` in the output frame with the same orientation;
the right imager is ``baseline_mm`` further along +x (rectified pair), and an
active camera's projector sits at ``projector_mm``.

Where the preset figures come from
----------------------------------
``D415`` (Intel RealSense D415, active stereo):
    output 1280 x 720, fx = fy = 930 px: the figure given in issue 3 for the
    paper's camera (the D400 datasheet's colour HFOV 69.4 deg gives 924 px).
    Baseline 55 mm: D400 datasheet (Intel doc. 337029). IR focal 1005 px:
    datasheet depth HFOV 65 deg at 1280 px, 640 / tan(32.5 deg). Subpixel
    sigma 0.08 px: Intel's white paper "Tuning depth cameras for best
    performance" (Grunnet-Jepsen et al.), typical RMS subpixel of a
    well-textured scene, used in its formula RMS = z^2 sigma / (f B). Min-Z
    450 mm: datasheet minimum depth at 1280 x 720 (about 0.45 m). The colour
    imager sits about 15 mm from the left imager (datasheet mechanical
    drawing, approximate: the colour imager is 15 mm to the left of the left
    imager, so the left imager sits at x = +15 mm); the projector midway
    between the imagers.
``D435`` (Intel RealSense D435, active stereo):
    output 1280 x 720, fx = fy = 640 px: issue 3's figure (the datasheet's
    depth HFOV 87 deg gives 675 px; the output frame here is the depth-sized
    frame). Baseline 50 mm: D400 datasheet. IR focal 640 px (same frame).
    Subpixel sigma 0.08 px: Intel white paper as above. Min-Z 280 mm:
    datasheet minimum depth at 1280 x 720 (about 0.28 m). Colour imager offset
    about 15 mm (approximate, datasheet drawing).
``ZEDM`` (StereoLabs ZED Mini, passive stereo):
    output 1280 x 720 (HD720), fx = fy = 700 px: issue 3's figure (the
    datasheet's 90 deg HFOV at 1280 px gives 640 px; HD720 calibrations are
    near 700 px). Baseline 63 mm: StereoLabs ZED Mini datasheet. The left
    imager is the colour camera, so its offset is zero and the IR focal
    equals fx. Min depth 100 mm: datasheet depth range 0.1 to 15 m.
    Subpixel sigma 0.15 px: an assumption (no published figure; passive
    matching on weaker texture is taken to be about twice the D400 typical).

JSON files
----------
``--camera path.json`` reads an object with the fields of
:class:`CameraModel` (``width``, ``height``, ``fx``, ``fy``, ``baseline_mm``
... ``left_imager_mm`` and ``projector_mm`` as 3-lists); omitted optional
fields take the defaults below.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError

__all__ = ["PRESETS", "CameraModel", "load_camera"]


@dataclass(frozen=True)
class CameraModel:
    """A simulated RGBD stereo camera.

    Attributes
    ----------
    name : str
        Preset name or file stem.
    width, height : int
        Output (colour/depth-aligned) image size, px.
    fx, fy : float
        Output focal lengths, px.
    ppx, ppy : float or None
        Output principal point, px; ``None`` means the image centre
        ``((width - 1) / 2, (height - 1) / 2)``.
    baseline_mm : float
        Distance between the stereo imagers' centres, mm.
    ir_focal_px : float
        Focal length of the rectified stereo imagers, px (used for disparity).
    active : bool
        The camera projects an IR dot pattern (RealSense); passive stereo
        (ZED) matches surface texture only.
    subpixel_sigma_px : float
        Standard deviation of the disparity error, px.
    disparity_step_px : float
        Disparity quantisation step, px (RealSense and OpenCV: 1/16 or 1/32).
    min_depth_mm : float
        Nearest depth the matcher's disparity range reaches, mm.
    max_depth_mm : float
        Farthest depth reported, mm.
    left_imager_mm : (3,) float, mm
        Centre of the left (reference) stereo imager in the output frame.
    projector_mm : (3,) float, mm
        Centre of the dot projector in the output frame (active cameras).
    """

    name: str
    width: int
    height: int
    fx: float
    fy: float
    baseline_mm: float
    ir_focal_px: float
    active: bool
    subpixel_sigma_px: float
    ppx: float | None = None
    ppy: float | None = None
    disparity_step_px: float = 1.0 / 32.0
    min_depth_mm: float = 300.0
    max_depth_mm: float = 10_000.0
    left_imager_mm: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))
    projector_mm: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        problems = []
        for name in ("baseline_mm", "ir_focal_px", "subpixel_sigma_px", "disparity_step_px",
                     "min_depth_mm", "max_depth_mm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                problems.append(f"{name} = {v!r} must be a non-negative number")
        if not problems and (self.baseline_mm <= 0 or self.ir_focal_px <= 0):
            problems.append("baseline_mm and ir_focal_px must be positive")
        if not problems and self.min_depth_mm >= self.max_depth_mm:
            problems.append(f"min_depth_mm {self.min_depth_mm} must be below max_depth_mm {self.max_depth_mm}")
        for name in ("left_imager_mm", "projector_mm"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.isfinite(v).all():
                problems.append(f"{name} must be 3 finite numbers (mm)")
        if problems:
            raise DepthfixError(f"invalid camera {self.name!r}", problems=problems,
                                hint="see depthfix.simulator.cameras for the fields and their units")
        self.intrinsics()  # validates size, focal lengths and principal point

    def intrinsics(self, depth_scale: float = 0.0001) -> Intrinsics:
        """The output frame's :class:`~depthfix.camera.Intrinsics` (no distortion)."""
        ppx = (self.width - 1) / 2.0 if self.ppx is None else float(self.ppx)
        ppy = (self.height - 1) / 2.0 if self.ppy is None else float(self.ppy)
        return Intrinsics(width=int(self.width), height=int(self.height), fx=float(self.fx),
                          fy=float(self.fy), ppx=ppx, ppy=ppy, depth_scale=depth_scale)

    def ir_intrinsics(self) -> Intrinsics:
        """Intrinsics of each rectified stereo imager: output size, ``ir_focal_px``, centred."""
        return Intrinsics(width=int(self.width), height=int(self.height), fx=float(self.ir_focal_px),
                          fy=float(self.ir_focal_px), ppx=(self.width - 1) / 2.0,
                          ppy=(self.height - 1) / 2.0)

    @property
    def left_mm(self) -> np.ndarray:
        """(3,) float, mm: the left imager's centre in the output frame."""
        return np.asarray(self.left_imager_mm, dtype=float)

    @property
    def right_mm(self) -> np.ndarray:
        """(3,) float, mm: the right imager's centre in the output frame."""
        return self.left_mm + np.array([self.baseline_mm, 0.0, 0.0])

    @property
    def projector(self) -> np.ndarray:
        """(3,) float, mm: the projector's centre in the output frame."""
        return np.asarray(self.projector_mm, dtype=float)

    def depth_sigma_mm(self, z_mm: np.ndarray | float) -> np.ndarray:
        """Stereo depth noise ``z**2 * subpixel_sigma_px / (ir_focal_px * baseline_mm)``, mm."""
        z = np.asarray(z_mm, dtype=float)
        return z * z * self.subpixel_sigma_px / (self.ir_focal_px * self.baseline_mm)

    def to_json(self) -> dict[str, Any]:
        """The camera as recorded in ``truth.json`` (and readable by :func:`load_camera`)."""
        d = dataclasses.asdict(self)
        d["left_imager_mm"] = list(self.left_imager_mm)
        d["projector_mm"] = list(self.projector_mm)
        return d


PRESETS: dict[str, CameraModel] = {
    "D415": CameraModel(name="D415", width=1280, height=720, fx=930.0, fy=930.0, baseline_mm=55.0,
                        ir_focal_px=1005.0, active=True, subpixel_sigma_px=0.08, min_depth_mm=450.0,
                        left_imager_mm=(15.0, 0.0, 0.0), projector_mm=(42.5, 0.0, 0.0)),
    "D435": CameraModel(name="D435", width=1280, height=720, fx=640.0, fy=640.0, baseline_mm=50.0,
                        ir_focal_px=640.0, active=True, subpixel_sigma_px=0.08, min_depth_mm=280.0,
                        left_imager_mm=(15.0, 0.0, 0.0), projector_mm=(40.0, 0.0, 0.0)),
    "ZEDM": CameraModel(name="ZEDM", width=1280, height=720, fx=700.0, fy=700.0, baseline_mm=63.0,
                        ir_focal_px=700.0, active=False, subpixel_sigma_px=0.15, min_depth_mm=100.0,
                        max_depth_mm=15_000.0),
}
_ALIASES = {"ZED-MINI": "ZEDM", "ZEDMINI": "ZEDM", "ZED_MINI": "ZEDM", "ZED MINI": "ZEDM"}


def load_camera(spec: str | Path | CameraModel) -> CameraModel:
    """A camera from a preset name (case-insensitive) or a JSON file.

    Parameters
    ----------
    spec : str, Path or CameraModel
        ``"D415"``, ``"D435"``, ``"ZEDM"`` (also ``"zed-mini"``), a path to a
        JSON file (see the module docstring), or a model (returned as is).

    Raises
    ------
    DepthfixError
        For an unknown preset (listing the known ones) or a bad JSON file.
    """
    if isinstance(spec, CameraModel):
        return spec
    text = str(spec)
    key = text.upper()
    key = _ALIASES.get(key, key)
    if key in PRESETS:
        return PRESETS[key]
    path = Path(text)
    if path.suffix.lower() != ".json":
        raise DepthfixError(f"unknown camera preset {text!r}",
                            hint=f"known presets: {', '.join(PRESETS)}; or pass a camera .json file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DepthfixError(f"camera file {path} not found",
                            hint=f"known presets: {', '.join(PRESETS)}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DepthfixError(f"cannot read camera file {path}: {exc}") from None
    if not isinstance(data, dict):
        raise DepthfixError(f"camera file {path} must hold a JSON object")
    names = {f.name for f in dataclasses.fields(CameraModel)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise DepthfixError(f"camera file {path} has unknown fields {', '.join(unknown)}",
                            hint=f"fields: {', '.join(sorted(names))}")
    data.setdefault("name", path.stem)
    required = [f.name for f in dataclasses.fields(CameraModel)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [k for k in required if k not in data]
    if missing:
        raise DepthfixError(f"camera file {path} lacks {', '.join(missing)}")
    try:
        for k in ("left_imager_mm", "projector_mm"):
            if k in data:
                data[k] = tuple(float(x) for x in data[k])
        for k in ("width", "height"):
            data[k] = int(data[k])
        for k in ("fx", "fy", "baseline_mm", "ir_focal_px", "subpixel_sigma_px", "disparity_step_px",
                  "min_depth_mm", "max_depth_mm"):
            if k in data:
                data[k] = float(data[k])
        data["active"] = bool(data["active"])
    except (TypeError, ValueError) as exc:
        raise DepthfixError(f"camera file {path} has a bad value: {exc}") from None
    return CameraModel(**data)
