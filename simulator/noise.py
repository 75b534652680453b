"""Depth noise models: one protocol, one registry.

A noise model is a frozen dataclass subclassing :class:`NoiseModel`: its
``name``, its parameters as fields (validated when it is made), and
``apply(rendering, rng)``, which turns the exact pixel-centre ray cast of a
:class:`Rendering` into the camera's depth image. Defining the class registers
it in :data:`NOISE_MODELS`, where :func:`parse_noise` finds it by name; that
one definition is all a new model needs. ``to_json()`` (what ``truth.json``
records) comes from the base class.

The command-line form is ``NAME``, ``NAME:VALUE`` (a model's required first
parameter) or ``NAME:FIELD=VALUE,FIELD=VALUE``: ``gaussian:0.5``,
``stereo:grazing_start_deg=60,occlusion=false``.

``none``
    The exact z of the ray hit at each pixel centre.
``gaussian:SIGMA_MM``
    Each point moves along its pixel's ray by a normal error of standard
    deviation ``sigma_mm`` (so z changes by that error times ``z / range``).
``stereo``
    The analytic stereo model. Disparity ``d = f B / z`` (f the IR focal
    length, B the baseline) gets a normal error of ``subpixel_sigma_px`` and
    is quantised to ``disparity_step_px``, so ``sigma_z = z**2 sigma_d / (f B)``.
    Pixels are dropped where the disparity leaves the matcher's range, where
    the surface is seen at a grazing angle (a linear ramp of drop probability
    between ``grazing_start_deg`` and ``grazing_end_deg`` from the normal),
    and where either stereo imager, or the projector of an active camera,
    cannot see the point (a shadow ray from the hit point to its centre).
``sgbm``
    Left and right IR images matched with OpenCV's StereoSGBM
    (:mod:`depthfix.simulator.sgbm`).
``window``
    The ``stereo`` model with the matching window's effects: each pixel
    reports the disparity of the feature its window locks on to, up to half a
    window away, and a left-right check drops the pixels where that changes
    along the baseline (:mod:`depthfix.simulator.window`). The demo's model:
    its presets are calibrated against the paper's Tables I and II.
``tof``
    Four-tap AMCW time of flight with shot noise, amplitude invalidation and
    mixed (flying) pixels at depth edges (:mod:`depthfix.simulator.tof`).

>>> parse_noise("gaussian:0.5").to_json()
{'name': 'gaussian', 'sigma_mm': 0.5}
>>> sorted(NOISE_MODELS)
['gaussian', 'none', 'sgbm', 'stereo', 'tof', 'window']
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from depthfix.bounds import check_int, check_number
from depthfix.errors import DepthfixError, ParameterError
from depthfix.simulator.stereo import apply_stereo

if TYPE_CHECKING:  # the registry stays light: ``depthfix simulate --help`` lists it without loading trimesh
    from depthfix.camera import Intrinsics
    from depthfix.pose import Pose
    from depthfix.raycast import PixelCast
    from depthfix.simulator.cameras import CameraModel
    from depthfix.simulator.paint import Lighting, MarkerSticker
    from depthfix.simulator.scene import Scene

__all__ = ["NOISE_MODELS", "GaussianNoise", "NoNoise", "NoiseModel", "Rendering", "SgbmNoise", "StereoNoise",
           "TofNoise", "WindowNoise", "apply_stereo", "noise_help", "parse_noise"]


@dataclass(frozen=True, eq=False)
class Rendering:
    """What a noise model reads: the scene, the camera, and its exact pixel-centre cast.

    Attributes
    ----------
    scene : Scene
    stickers : list of MarkerSticker
    camera : CameraModel
    lighting : Lighting
        Room light (IR and colour images).
    cast : PixelCast
        The output frame's pixel-centre rays and their first hits.
    """

    scene: Scene = field(repr=False)
    stickers: list[MarkerSticker] = field(repr=False)
    camera: CameraModel
    lighting: Lighting
    cast: PixelCast = field(repr=False)

    @property
    def intrinsics(self) -> Intrinsics:
        """The output frame."""
        return self.cast.intrinsics

    @property
    def pose(self) -> Pose:
        """The output frame's pose."""
        return self.cast.pose


NOISE_MODELS: dict[str, type[NoiseModel]] = {}
"""Every noise model by name, filled as the classes are defined."""


class NoiseModel:
    """The protocol of a depth noise model (subclasses are frozen dataclasses).

    Class attributes
    ----------------
    name : str
        Registry and command-line name.
    summary : str
        One line for ``--help``.
    rig : str or None
        The camera rig it needs (``"stereo"``, ``"tof"``), or None.
    uses_depth_range : bool
        The fixture must lie in the camera's depth range.
    """

    name: ClassVar[str]
    summary: ClassVar[str]
    rig: ClassVar[str | None] = None
    uses_depth_range: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "name" in cls.__dict__:
            NOISE_MODELS[cls.name] = cls

    def apply(self, rendering: Rendering, rng: np.random.Generator) -> np.ndarray:
        """The camera's depth image.

        Parameters
        ----------
        rendering : Rendering
        rng : numpy.random.Generator
            The capture's only source of randomness.

        Returns
        -------
        (height, width) float, mm
            z per pixel, NaN where the camera reports no depth.
        """
        raise NotImplementedError

    def to_json(self) -> dict[str, Any]:
        """The model and its parameters, as recorded in ``truth.json``."""
        return {"name": self.name, **dataclasses.asdict(self)}  # type: ignore[call-overload]

    def check_camera(self, camera: CameraModel) -> None:
        """Refuse a camera this model cannot describe."""
        if self.rig is not None and camera.camera_kind.rig != self.rig:
            raise DepthfixError(f"noise {self.name} needs a {self.rig} camera, but the {camera.name} is "
                                f"{camera.kind}", hint=f"use --noise {camera.camera_kind.default_noise}, none or "
                                                       "gaussian:SIGMA_MM")


@dataclass(frozen=True)
class NoNoise(NoiseModel):
    """Exact depth."""

    name: ClassVar[str] = "none"
    summary: ClassVar[str] = "exact z of the ray hit at each pixel centre"

    def apply(self, rendering: Rendering, rng: np.random.Generator) -> np.ndarray:  # noqa: D102
        return rendering.cast.depth_mm


@dataclass(frozen=True)
class GaussianNoise(NoiseModel):
    """Normal error along the ray.

    Attributes
    ----------
    sigma_mm : float
        Standard deviation of the error along the ray, mm.
    """

    sigma_mm: float
    name: ClassVar[str] = "gaussian"
    summary: ClassVar[str] = "normal error of SIGMA_MM along each ray (gaussian:SIGMA_MM)"

    def __post_init__(self) -> None:
        check_number("sigma_mm", self.sigma_mm, low=0.0, high=1000.0)

    def apply(self, rendering: Rendering, rng: np.random.Generator) -> np.ndarray:  # noqa: D102
        cast = rendering.cast
        depth = cast.depth_mm.reshape(-1).copy()
        ok = np.flatnonzero(cast.hits.hit)
        rays = np.take(cast.rays_camera, ok, axis=0)  # take: rows, fast
        along_mm = rng.normal(0.0, self.sigma_mm, size=len(ok))
        depth[ok] += along_mm / np.sqrt(np.einsum("ij,ij->i", rays, rays))
        return depth.reshape(cast.depth_mm.shape)


@dataclass(frozen=True)
class StereoNoise(NoiseModel):
    """The analytic stereo model (disparity noise, quantisation, dropouts).

    Attributes
    ----------
    grazing_start_deg : float
        Angle between the surface normal and the line of sight where dropouts start, degrees.
    grazing_end_deg : float
        Angle where every pixel is dropped, degrees.
    occlusion : bool
        Drop pixels that a stereo imager (or the projector) cannot see.
    """

    grazing_start_deg: float = 70.0
    grazing_end_deg: float = 85.0
    occlusion: bool = True
    name: ClassVar[str] = "stereo"
    summary: ClassVar[str] = "analytic stereo: z^2 disparity noise, quantisation, grazing and occlusion dropouts"
    rig: ClassVar[str | None] = "stereo"
    uses_depth_range: ClassVar[bool] = True

    def __post_init__(self) -> None:
        check_number("grazing_start_deg", self.grazing_start_deg, low=0.0, high=90.0)
        check_number("grazing_end_deg", self.grazing_end_deg, low=self.grazing_start_deg, high=90.0)

    def apply(self, rendering: Rendering, rng: np.random.Generator) -> np.ndarray:  # noqa: D102
        return apply_stereo(rendering, self, rng)


@dataclass(frozen=True)
class SgbmNoise(NoiseModel):
    """Rendered IR stereo pair matched by OpenCV StereoSGBM.

    Attributes
    ----------
    block_size_px : int
        SGBM matching block size, px (odd).
    uniqueness_ratio : int
        SGBM uniqueness margin, percent.
    speckle_window_px : int
        Largest speckle (in pixels) that SGBM's filter removes.
    speckle_range_px : int
        Disparity variation allowed inside a speckle, px.
    dot_count : int
        Number of projected dots over the projector's field of view (active
        cameras). An approximation: chosen so that a matching block at about
        600 mm sees about one dot, which with the ambient IR texture is what
        makes a D400 match.
    dot_gain : float
        Brightness of a dot relative to a white surface under the room light.
    ir_noise_dn : float
        Standard deviation of the IR sensor noise, DN (8-bit).
    """

    block_size_px: int = 5
    uniqueness_ratio: int = 10
    speckle_window_px: int = 100
    speckle_range_px: int = 2
    dot_count: int = 20000
    dot_gain: float = 1.2
    ir_noise_dn: float = 1.5
    name: ClassVar[str] = "sgbm"
    summary: ClassVar[str] = "left and right IR images matched by OpenCV StereoSGBM"
    rig: ClassVar[str | None] = "stereo"
    uses_depth_range: ClassVar[bool] = True

    def __post_init__(self) -> None:
        check_int("block_size_px", self.block_size_px, low=1, high=51)
        check_int("uniqueness_ratio", self.uniqueness_ratio, low=0, high=100)
        check_int("speckle_window_px", self.speckle_window_px, low=0, high=10_000)
        check_int("speckle_range_px", self.speckle_range_px, low=0, high=1000)
        check_int("dot_count", self.dot_count, low=0, high=10_000_000)
        check_number("dot_gain", self.dot_gain, low=0.0, high=100.0)
        check_number("ir_noise_dn", self.ir_noise_dn, low=0.0, high=255.0)

    def apply(self, rendering: Rendering, rng: np.random.Generator) -> np.ndarray:  # noqa: D102
        from depthfix.simulator.sgbm import sgbm_depth

        return sgbm_depth(rendering, self, rng).depth_mm


@dataclass(frozen=True)
class WindowNoise(StereoNoise):
    """The analytic stereo model with the matching window's effects (:mod:`depthfix.simulator.window`).

    The window, its left-right check, the texture-starved windows' noise and
    the feature spacing come from the camera (``StereoRig.window_px``,
    ``lr_check_px``, ``weak_fraction``, ``weak_sigma_px``,
    ``feature_spacing_px``); the paper's presets are calibrated against its
    Tables I and II.

    Attributes
    ----------
    grazing_start_deg, grazing_end_deg : float
        As :class:`StereoNoise`'s (inherited, with its checks).
    occlusion : bool
        As :class:`StereoNoise`'s.
    """

    name: ClassVar[str] = "window"
    summary: ClassVar[str] = ("stereo with the matching window: depth smearing and edge fattening the left-right "
                              "check lets through on horizontal structure; calibrated to the paper")

    def apply(self, rendering: Rendering, rng: np.random.Generator) -> np.ndarray:  # noqa: D102
        from depthfix.simulator.window import window_depth

        return window_depth(rendering, self, rng)


@dataclass(frozen=True)
class TofNoise(NoiseModel):
    """AMCW time of flight (see :mod:`depthfix.simulator.tof`); the sensor's figures come from the camera.

    Attributes
    ----------
    shot_noise : bool
        Draw the taps' Poisson shot noise (off: the noise-free phase, mixed pixels only).
    flying_pixels : bool
        Mix the returns of the 9 sub-pixel samples at depth edges (off: the pixel centre's alone).
    """

    shot_noise: bool = True
    flying_pixels: bool = True
    name: ClassVar[str] = "tof"
    summary: ClassVar[str] = "time of flight: amplitude-dependent shot noise, invalidation, flying pixels at edges"
    rig: ClassVar[str | None] = "tof"
    uses_depth_range: ClassVar[bool] = True

    def apply(self, rendering: Rendering, rng: np.random.Generator) -> np.ndarray:  # noqa: D102
        from depthfix.simulator.tof import tof_depth

        return tof_depth(rendering, self, rng).depth_mm


def noise_help() -> str:
    """One line per registered model, for ``--help``."""
    return "; ".join(f"{name}: {cls.summary}" for name, cls in NOISE_MODELS.items())


def _known() -> str:
    return ", ".join(NOISE_MODELS) + " (gaussian:SIGMA_MM, e.g. gaussian:0.5; NAME:FIELD=VALUE,...)"


def _value(cls: type[NoiseModel], spec: str, name: str, text: str) -> Any:
    kinds = {f.name: str(f.type) for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    if name not in kinds:
        raise ParameterError("noise", spec, f"has no parameter {name!r}; {cls.name} takes "
                             f"{', '.join(kinds) or 'none'}", hint=f"known: {_known()}")
    kind = kinds[name]
    try:
        if kind == "bool":
            if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError(text)
            return text.lower() in ("true", "1", "yes")
        return int(text) if kind == "int" else float(text)
    except ValueError:
        raise ParameterError("noise", spec, f"needs a {kind} for {name}, got {text!r}", hint=f"known: {_known()}") \
            from None


def parse_noise(spec: str | NoiseModel) -> NoiseModel:
    """A noise model from its command-line form (see the module docstring).

    Parameters
    ----------
    spec : str or NoiseModel
        ``"none"``, ``"gaussian:SIGMA_MM"``, ``"stereo"``, ``"sgbm"``, ``"tof"``,
        with ``:FIELD=VALUE,...``; a model is returned as is.

    Raises
    ------
    ParameterError
        Named ``noise``: an unknown model, an unknown parameter or a bad value
        (naming the model's own parameter, ``sigma_mm = nan must be a finite number``).
    """
    if isinstance(spec, NoiseModel):
        return spec
    if not isinstance(spec, str):
        raise ParameterError("noise", spec, "must be a noise model name", hint=f"known: {_known()}")
    name, _, arg = spec.strip().partition(":")
    cls = NOISE_MODELS.get(name.lower())
    if cls is None:
        raise ParameterError("noise", spec, "is not a known noise model", hint=f"known: {_known()}")
    fields = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    required = [f.name for f in dataclasses.fields(cls)  # type: ignore[arg-type]
                if f.default is dataclasses.MISSING]
    kwargs: dict[str, Any] = {}
    for i, item in enumerate(p for p in arg.replace(" ", "").split(",") if p) if arg else ():
        key, eq, text = item.partition("=")
        if not eq:  # only a required first parameter may be given by value (gaussian:0.5)
            if i > 0 or not required or required[0] != fields[0]:
                raise ParameterError("noise", spec, f"takes no positional parameter {item!r}"
                                     + (f"; write {fields[0]}={item}" if fields else ""), hint=f"known: {_known()}")
            key, text = fields[0], item
        kwargs[key] = _value(cls, spec, key, text)
    missing = [name for name in required if name not in kwargs]
    if missing:
        raise ParameterError("noise", spec, f"needs {', '.join(missing)} (e.g. {cls.name}:0.5)",
                             hint=f"known: {_known()}")
    try:
        return cls(**kwargs)
    except ParameterError as exc:
        raise ParameterError("noise", spec, f"has {exc.message}", hint=f"known: {_known()}") from None
