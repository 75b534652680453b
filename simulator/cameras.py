"""Camera kinds, camera presets and camera JSON files: one registry.

A simulated camera has an output frame, the colour frame depth is aligned to
(what a capture's ``color.png``, ``depth.png`` and ``intrinsics.json``
describe), with its own lens (:mod:`depthfix.lens`), and a depth sensor of
one :data:`CAMERA_KINDS` kind:

- a stereo kind (``active-stereo``, ``passive-stereo``) has a
  :class:`StereoRig`: a rectified pair whose left imager sits at
  ``left_imager_mm`` in the output frame with the same orientation, the right
  imager ``baseline_mm`` further along +x, and (active) a dot projector at
  ``projector_mm``;
- ``tof`` has a :class:`TofSensor`: an amplitude-modulated continuous-wave
  time-of-flight sensor whose pixels are the output frame's.

Each preset is one entry of :data:`PRESETS`, with the sources of its figures
in its ``notes``; :func:`camera_table` is the README's table of them and
:func:`paper_presets` the cameras of the paper's Table I (the demo's). A
camera can also be a JSON file (:func:`load_camera`): the fields of
:class:`CameraModel`, with ``stereo`` or ``tof`` as an object of the rig's
fields (a file of the older flat form, ``baseline_mm`` ... and ``active`` at
the top, is read too).

>>> [name for name in PRESETS]
['D415', 'D435', 'ZEDM', 'K4A']
>>> cam = load_camera("zed-mini")
>>> cam.kind, cam.stereo.baseline_mm, round(float(cam.depth_sigma_mm(610.0)), 3)
('passive-stereo', 63.0, 0.844)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix.bounds import check_int, check_number
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError, ParameterError
from depthfix.jsonio import read_object
from depthfix.simulator.calibration import D4_WINDOW_NOTES, PAPER_FIT

__all__ = ["CAMERA_KINDS", "PRESETS", "CameraKind", "CameraModel", "StereoRig", "TofSensor", "camera_from_json",
           "camera_table", "find_kind", "load_camera", "paper_presets"]

_SPEED_OF_LIGHT_MM_PER_S = 299_792_458_000.0


def _vector(name: str, value: Any) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, "must be 3 numbers, mm") from None
    if len(v) != 3 or not np.isfinite(v).all() or max(map(abs, v)) > 10_000:
        raise ParameterError(name, value, "must be 3 finite numbers within 10 m, mm")
    return v  # type: ignore[return-value]


@dataclass(frozen=True)
class CameraKind:
    """A depth-sensing technology.

    Attributes
    ----------
    name : str
    description : str
    rig : {"stereo", "tof"}
        Which :class:`CameraModel` field holds its sensor.
    projector : bool
        Stereo with an IR dot projector (RealSense) rather than surface texture alone.
    default_noise : str
        The noise model that describes it (``depthfix simulate --noise``).
    """

    name: str
    description: str
    rig: str
    projector: bool
    default_noise: str


CAMERA_KINDS: dict[str, CameraKind] = {k.name: k for k in (
    CameraKind("active-stereo", "stereo pair with an IR dot projector", "stereo", True, "stereo"),
    CameraKind("passive-stereo", "stereo pair matching surface texture only", "stereo", False, "stereo"),
    CameraKind("tof", "amplitude-modulated continuous-wave time of flight", "tof", False, "tof"),
)}


def find_kind(name: str) -> CameraKind:
    """The kind of a name; a :class:`~depthfix.errors.ParameterError` listing the kinds otherwise."""
    if name not in CAMERA_KINDS:
        raise ParameterError("kind", name, f"must be one of {', '.join(CAMERA_KINDS)}")
    return CAMERA_KINDS[name]


@dataclass(frozen=True)
class StereoRig:
    """The stereo imagers of a stereo camera.

    Attributes
    ----------
    baseline_mm : float
        Distance between the imagers' centres, mm.
    ir_focal_px : float
        Focal length of the rectified imagers, px (used for disparity).
    subpixel_sigma_px : float
        Standard deviation of the disparity error, px.
    disparity_step_px : float
        Disparity quantisation step, px (RealSense and OpenCV: 1/16 or 1/32).
    window_px, lr_check_px, weak_fraction, weak_sigma_px, feature_spacing_px
        The ``window`` noise model's matcher (:mod:`depthfix.simulator.window`):
        window width and height, px; largest left-right disagreement that
        passes, px (0: no check); fraction of windows that see too little
        texture (an active camera's windows without a dot) and their disparity
        noise, px; how much farther along y a window without texture along x
        locks, px.
    left_imager_mm : (3,) float, mm
        Centre of the left (reference) imager in the output frame.
    projector_mm : (3,) float, mm
        Centre of the dot projector in the output frame (active cameras).
    """

    baseline_mm: float
    ir_focal_px: float
    subpixel_sigma_px: float
    disparity_step_px: float = 1.0 / 32.0
    window_px: int = 5
    lr_check_px: float = 1.0
    weak_fraction: float = 0.0
    weak_sigma_px: float = 0.0
    feature_spacing_px: float = 0.0
    left_imager_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    projector_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        check_number("baseline_mm", self.baseline_mm, low=0.0, high=2000.0, low_open=True)
        check_number("ir_focal_px", self.ir_focal_px, low=1.0, high=1e6)
        check_number("subpixel_sigma_px", self.subpixel_sigma_px, low=0.0, high=100.0)
        check_number("disparity_step_px", self.disparity_step_px, low=0.0, high=16.0)
        check_int("window_px", self.window_px, low=1, high=51)
        check_number("lr_check_px", self.lr_check_px, low=0.0, high=1000.0)
        check_number("weak_fraction", self.weak_fraction, low=0.0, high=1.0)
        check_number("weak_sigma_px", self.weak_sigma_px, low=0.0, high=100.0)
        check_number("feature_spacing_px", self.feature_spacing_px, low=0.0, high=1000.0)
        object.__setattr__(self, "left_imager_mm", _vector("left_imager_mm", self.left_imager_mm))
        object.__setattr__(self, "projector_mm", _vector("projector_mm", self.projector_mm))


@dataclass(frozen=True)
class TofSensor:
    """An AMCW time-of-flight sensor (see :mod:`depthfix.simulator.tof` for the model).

    Attributes
    ----------
    modulation_mhz : float
        Modulation frequency of the illumination, MHz.
    demodulation_contrast : float
        Fraction of the signal that is demodulated (0 to 1].
    signal_e_at_1m : float
        Mean signal electrons per tap from a white (albedo 1) surface facing
        the camera 1 m away; it scales as albedo x cos(incidence) / range**2.
    ambient_e : float
        Background electrons per tap (room light, dark current).
    min_amplitude_e : float
        Pixels whose demodulated amplitude is below this are invalidated, electrons.
    emitter_mm : (3,) float, mm
        Centre of the illuminator in the output frame.
    """

    modulation_mhz: float
    demodulation_contrast: float
    signal_e_at_1m: float
    ambient_e: float
    min_amplitude_e: float
    emitter_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        check_number("modulation_mhz", self.modulation_mhz, low=0.0, high=10_000.0, low_open=True)
        check_number("demodulation_contrast", self.demodulation_contrast, low=0.0, high=1.0, low_open=True)
        check_number("signal_e_at_1m", self.signal_e_at_1m, low=0.0, high=1e9, low_open=True)
        check_number("ambient_e", self.ambient_e, low=0.0, high=1e9)
        check_number("min_amplitude_e", self.min_amplitude_e, low=0.0, high=1e9)
        object.__setattr__(self, "emitter_mm", _vector("emitter_mm", self.emitter_mm))

    @property
    def ambiguity_range_mm(self) -> float:
        """``c / (2 f)``: the range at which the phase wraps, mm."""
        return _SPEED_OF_LIGHT_MM_PER_S / (2e6 * self.modulation_mhz)


@dataclass(frozen=True)
class CameraModel:
    """A simulated RGBD camera.

    Attributes
    ----------
    name : str
        Preset name or file stem.
    kind : str
        A :data:`CAMERA_KINDS` name.
    width, height : int
        Output (colour, depth-aligned) image size, px.
    fx, fy : float
        Output focal lengths, px.
    ppx, ppy : float or None
        Output principal point, px; ``None`` means the image centre.
    min_depth_mm, max_depth_mm : float
        The depth range the sensor reports, mm.
    lens_model : str
        Lens distortion model of the output frame (:mod:`depthfix.lens`).
    lens_coeffs : tuple of float
        Its coefficients.
    stereo : StereoRig or None
        The stereo kinds' imagers.
    tof : TofSensor or None
        The ``tof`` kind's sensor.
    fps : float
        Frame rate, Hz (timestamps of sequence captures).
    notes : str
        Where the figures come from.
    paper : bool
        One of the paper's cameras (Table I), simulated by ``depthfix demo``.
    """

    name: str
    kind: str
    width: int
    height: int
    fx: float
    fy: float
    min_depth_mm: float
    max_depth_mm: float
    ppx: float | None = None
    ppy: float | None = None
    lens_model: str = "none"
    lens_coeffs: tuple[float, ...] = ()
    stereo: StereoRig | None = None
    tof: TofSensor | None = None
    fps: float = 30.0
    notes: str = field(default="", compare=False)
    paper: bool = field(default=False, compare=False)

    def __post_init__(self) -> None:
        kind = find_kind(self.kind)
        check_number("min_depth_mm", self.min_depth_mm, low=0.0, high=1e6, low_open=True)
        check_number("max_depth_mm", self.max_depth_mm, low=0.0, high=1e6, low_open=True)
        check_number("fps", self.fps, low=0.0, high=10_000.0, low_open=True)
        if self.min_depth_mm >= self.max_depth_mm:
            raise ParameterError("min_depth_mm", self.min_depth_mm, f"must be below max_depth_mm {self.max_depth_mm}")
        rig = self.stereo if kind.rig == "stereo" else self.tof
        other = self.tof if kind.rig == "stereo" else self.stereo
        if rig is None or other is not None:
            raise DepthfixError(f"camera {self.name!r} of kind {kind.name} needs {kind.rig!r} and no other rig",
                                hint="see depthfix.simulator.cameras for the fields and their units")
        object.__setattr__(self, "lens_coeffs", tuple(self.lens_coeffs) or (0.0,) * 5)
        self.intrinsics()  # validates size, focal lengths, principal point and lens

    @property
    def camera_kind(self) -> CameraKind:
        """The :class:`CameraKind`."""
        return CAMERA_KINDS[self.kind]

    @property
    def active(self) -> bool:
        """The camera projects an IR dot pattern."""
        return self.camera_kind.projector

    @property
    def pixels(self) -> int:
        """Output pixels, ``width * height``."""
        return int(self.width) * int(self.height)

    def intrinsics(self, depth_scale: float = 0.0001) -> Intrinsics:
        """The output frame's :class:`~depthfix.camera.Intrinsics`, lens included.

        A stereo camera's also carry its pair's ``baseline_mm`` and rectified
        focal length (``stereo_focal_px``, the rig's ``ir_focal_px``), which
        the evaluator's DQT subpixel RMS needs.
        """
        ppx = (self.width - 1) / 2.0 if self.ppx is None else self.ppx
        ppy = (self.height - 1) / 2.0 if self.ppy is None else self.ppy
        rig = self.stereo
        return Intrinsics(width=self.width, height=self.height, fx=self.fx, fy=self.fy, ppx=ppx, ppy=ppy,
                          depth_scale=depth_scale, model=self.lens_model, coeffs=tuple(self.lens_coeffs),
                          baseline_mm=None if rig is None else rig.baseline_mm,
                          stereo_focal_px=None if rig is None else rig.ir_focal_px)

    def ir_intrinsics(self) -> Intrinsics:
        """Intrinsics of each rectified stereo imager: output size, ``ir_focal_px``, centred, no distortion."""
        rig = self._stereo()
        return Intrinsics(width=self.width, height=self.height, fx=rig.ir_focal_px, fy=rig.ir_focal_px,
                          ppx=(self.width - 1) / 2.0, ppy=(self.height - 1) / 2.0)

    def _stereo(self) -> StereoRig:
        if self.stereo is None:
            raise DepthfixError(f"the {self.name} is a {self.kind} camera, not a stereo one")
        return self.stereo

    @property
    def left_mm(self) -> np.ndarray:
        """(3,) float, mm: the left imager's centre in the output frame."""
        return np.asarray(self._stereo().left_imager_mm, dtype=float)

    @property
    def right_mm(self) -> np.ndarray:
        """(3,) float, mm: the right imager's centre in the output frame."""
        return self.left_mm + np.array([self._stereo().baseline_mm, 0.0, 0.0])

    @property
    def projector(self) -> np.ndarray:
        """(3,) float, mm: the projector's centre in the output frame."""
        return np.asarray(self._stereo().projector_mm, dtype=float)

    def depth_sigma_mm(self, z_mm: np.ndarray | float) -> np.ndarray:
        """Stereo depth noise ``z**2 * subpixel_sigma_px / (ir_focal_px * baseline_mm)``, mm."""
        rig = self._stereo()
        z = np.asarray(z_mm, dtype=float)
        return z * z * rig.subpixel_sigma_px / (rig.ir_focal_px * rig.baseline_mm)

    def to_json(self) -> dict[str, Any]:
        """The camera as recorded in ``truth.json`` (and readable by :func:`load_camera`)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in ("stereo", "tof", "notes", "paper")}
        d["lens_coeffs"] = list(self.lens_coeffs)
        for name in ("stereo", "tof"):
            rig = getattr(self, name)
            if rig is not None:
                d[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(rig).items()}
        return d


PRESETS: dict[str, CameraModel] = {c.name: c for c in (
    CameraModel(
        name="D415", kind="active-stereo", width=1280, height=720, fx=930.0, fy=930.0, min_depth_mm=450.0,
        max_depth_mm=10_000.0, paper=True,
        stereo=StereoRig(baseline_mm=55.0, ir_focal_px=1005.0, subpixel_sigma_px=0.08, window_px=7,
                         weak_fraction=0.3, weak_sigma_px=0.9, feature_spacing_px=90.0,
                         left_imager_mm=(15.0, 0.0, 0.0), projector_mm=(42.5, 0.0, 0.0)),
        notes="Intel RealSense D415. fx = 930 px: the paper camera's figure in issue 3 (the D400 datasheet's "
              "colour HFOV 69.4 deg gives 924 px). Baseline 55 mm: D400 datasheet (Intel doc. 337029). IR focal "
              "1005 px: datasheet depth HFOV 65 deg at 1280 px. Subpixel sigma 0.08 px: Intel's white paper "
              "'Tuning depth cameras for best performance' (Grunnet-Jepsen et al.), typical RMS subpixel of a "
              "well-textured scene, in its RMS = z^2 sigma / (f B). Min-Z 450 mm: datasheet at 1280 x 720. Colour "
              "imager about 15 mm left of the left imager (datasheet drawing, approximate); projector midway. "
              + D4_WINDOW_NOTES),
    CameraModel(
        name="D435", kind="active-stereo", width=1280, height=720, fx=640.0, fy=640.0, min_depth_mm=280.0,
        max_depth_mm=10_000.0, paper=True,
        stereo=StereoRig(baseline_mm=50.0, ir_focal_px=640.0, subpixel_sigma_px=0.08, window_px=7,
                         weak_fraction=0.3, weak_sigma_px=0.9, feature_spacing_px=90.0,
                         left_imager_mm=(15.0, 0.0, 0.0), projector_mm=(40.0, 0.0, 0.0)),
        notes="Intel RealSense D435. fx = 640 px: issue 3's figure (the datasheet's depth HFOV 87 deg gives "
              "675 px; the output frame is the depth-sized one). Baseline 50 mm: D400 datasheet. Subpixel sigma "
              "0.08 px: Intel white paper as for the D415. Min-Z 280 mm: datasheet at 1280 x 720. Colour imager "
              "offset about 15 mm (approximate, datasheet drawing). " + D4_WINDOW_NOTES
              + " The same ASIC as the D415."),
    CameraModel(
        name="ZEDM", kind="passive-stereo", width=1920, height=1080, fx=1050.0, fy=1050.0, min_depth_mm=100.0,
        max_depth_mm=15_000.0, paper=True,
        stereo=StereoRig(baseline_mm=63.0, ir_focal_px=1050.0, subpixel_sigma_px=0.15, window_px=11,
                         lr_check_px=0.0, weak_fraction=0.45, weak_sigma_px=1.6, feature_spacing_px=90.0),
        notes="StereoLabs ZED Mini. HD1080: the paper's density against the D415 (1.37 on cylinders) needs it, as "
              "measured in the README's table of causes (HD720 at 700 px gives 0.57 of the D415's full density, "
              "HD1080 1.27). fx = 1050 px: the HD720 calibrations' 700 px (issue 3's figure) scaled by 1080/720. "
              "Baseline 63 mm: ZED Mini datasheet. The left imager is the colour camera. Depth range 0.1 to 15 m: "
              "datasheet. Subpixel sigma 0.15 px: an assumption (no published figure; passive matching taken as "
              "about twice the D400 typical). The `window` noise model's figures: no left-right check (the ZED "
              "SDK's depth is dense: the paper's highest density with about twice the D415's RMSE); window 11 px, "
              "weak fraction 0.45 (windows on the printed parts' weak texture) and weak sigma 1.6 px: calibrated "
              "against the paper's Table I under the constraint that its density stays the highest (a larger sigma "
              "or window moves more points beyond the 2 mm density tolerance); feature spacing 90 px: as the "
              "D400s (the ZED SDK's matcher is not published)."),
    CameraModel(
        name="K4A", kind="tof", width=640, height=576, fx=504.0, fy=504.0, min_depth_mm=500.0,
        max_depth_mm=3860.0,
        tof=TofSensor(modulation_mhz=200.0, demodulation_contrast=0.8, signal_e_at_1m=6500.0, ambient_e=500.0,
                      min_amplitude_e=40.0),
        notes="Microsoft Azure Kinect DK depth camera, NFOV unbinned mode: 640 x 576 px, operating range 0.5 to "
              "3.86 m (Azure Kinect DK hardware specification); the output frame is the depth camera's. fx = 504 "
              "px: the order of the factory calibrations of this mode (approximate; the lens distortion is left "
              "out). Modulation 200 MHz and demodulation contrast 0.8: of the order reported for its sensor by "
              "Bamji et al., ISSCC 2018 (multi-frequency unwrapping is taken as perfect). Signal 6500 e- at 1 m and "
              "ambient 500 e-: assumptions that give sigma of about 1.5 mm at 1 m on white, inside the "
              "specification's random-error bound (17 mm)."),
)}
_ALIASES = {"ZED-MINI": "ZEDM", "ZEDMINI": "ZEDM", "ZED_MINI": "ZEDM", "ZED MINI": "ZEDM",
            "AZURE-KINECT": "K4A", "AZUREKINECT": "K4A"}


def paper_presets() -> tuple[str, ...]:
    """The presets of the paper's cameras (Table I), in registry order: the demo's default cameras."""
    return tuple(name for name, cam in PRESETS.items() if cam.paper)


def camera_table() -> str:
    """The README's Markdown table of :data:`PRESETS`."""
    rows = ["| preset | kind | output px | fx px | depth sensor | depth range mm | paper | against the paper |",
            "|---|---|---|---|---|---|---|---|"]
    for cam in PRESETS.values():
        if cam.stereo is not None:
            r = cam.stereo
            sensor = (f"baseline {r.baseline_mm:g} mm, subpixel σ {r.subpixel_sigma_px:g} px; `window`: "
                      f"{r.window_px} px, weak {r.weak_fraction:g} at σ {r.weak_sigma_px:g} px, reach "
                      f"{r.feature_spacing_px:g} px, " + (f"L-R {r.lr_check_px:g} px" if r.lr_check_px else "no L-R"))
        else:
            assert cam.tof is not None
            sensor = f"{cam.tof.modulation_mhz:g} MHz, {cam.tof.signal_e_at_1m:g} e⁻ at 1 m"
        rows.append(f"| `{cam.name}` | {cam.kind} | {cam.width}×{cam.height} | {cam.fx:g} | {sensor} | "
                    f"{cam.min_depth_mm:g} to {cam.max_depth_mm:g} | {'yes' if cam.paper else ''} | "
                    f"{PAPER_FIT.get(cam.name, '')} |")
    return "\n".join(rows)


_LEGACY_STEREO = ("baseline_mm", "ir_focal_px", "subpixel_sigma_px", "disparity_step_px", "window_px",
                  "lr_check_px", "weak_fraction", "weak_sigma_px", "feature_spacing_px", "left_imager_mm",
                  "projector_mm")


def camera_from_json(data: Mapping[str, Any], name: str, source: str = "camera") -> CameraModel:
    """A camera from its JSON object (see the module docstring).

    Raises
    ------
    DepthfixError
        Unknown or missing fields, or invalid values, naming ``source``.
    """
    d = dict(data)
    if "stereo" not in d and any(k in d for k in _LEGACY_STEREO):  # the older flat form
        d["stereo"] = {k: d.pop(k) for k in _LEGACY_STEREO if k in d}
    if "active" in d and "kind" not in d:
        d["kind"] = "active-stereo" if d.pop("active") else "passive-stereo"
    d.pop("active", None)
    d.setdefault("name", name)
    fields = {f.name: f for f in dataclasses.fields(CameraModel)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise DepthfixError(f"{source} has unknown fields {', '.join(unknown)}",
                            hint=f"fields: {', '.join(sorted(fields))}")
    required = [f.name for f in fields.values()
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [k for k in required if k not in d]
    if missing:
        raise DepthfixError(f"{source} lacks {', '.join(missing)}", hint=f"fields: {', '.join(sorted(fields))}")
    try:
        for key, cls in (("stereo", StereoRig), ("tof", TofSensor)):
            if d.get(key) is not None:
                rig = d[key]
                if not isinstance(rig, Mapping):
                    raise DepthfixError(f"{source}: {key} must be an object of {cls.__name__} fields")
                names = {f.name for f in dataclasses.fields(cls)}
                bad = sorted(set(rig) - names)
                if bad:
                    raise DepthfixError(f"{source}: {key} has unknown fields {', '.join(bad)}",
                                        hint=f"fields: {', '.join(sorted(names))}")
                d[key] = cls(**rig)
        if isinstance(d.get("lens_coeffs"), list):
            d["lens_coeffs"] = tuple(d["lens_coeffs"])
        return CameraModel(**d)
    except TypeError as exc:
        raise DepthfixError(f"{source}: {exc}") from None
    except DepthfixError as exc:
        raise DepthfixError(f"{source} is invalid: {exc.message}", problems=exc.problems, hint=exc.hint) from None


def load_camera(spec: str | Path | CameraModel) -> CameraModel:
    """A camera from a preset name (case-insensitive) or a JSON file.

    Parameters
    ----------
    spec : str, Path or CameraModel
        A :data:`PRESETS` name (also ``"zed-mini"``), a path to a JSON file
        (see the module docstring), or a model (returned as is).

    Raises
    ------
    DepthfixError
        For an unknown preset (listing the known ones) or a bad JSON file.
    """
    if isinstance(spec, CameraModel):
        return spec
    text = str(spec)
    key = _ALIASES.get(text.upper(), text.upper())
    if key in PRESETS:
        return PRESETS[key]
    path = Path(text)
    if path.suffix.lower() != ".json":
        raise DepthfixError(f"unknown camera preset {text!r}",
                            hint=f"known presets: {', '.join(PRESETS)}; or pass a camera .json file")
    data = read_object(path, "camera file", hint=f"known presets: {', '.join(PRESETS)}")
    return camera_from_json(data, path.stem, f"camera file {path}")
