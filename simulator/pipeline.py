"""Render synthetic captures of a bundle with a known pose and known noise.

:func:`render_capture` renders one capture in memory (tests, planners);
:func:`simulate` renders ``n`` of them and writes them atomically, as ``n``
capture folders or as one sequence capture (:mod:`depthfix.sequence`) of
``n`` frames of the same pose.

Rendering: one ray per output pixel centre, through the camera's lens, from
the output (colour) camera, gives the exact depth (``none``); the colour
image is shaded and its markers painted from ``fixture.json``
(:mod:`depthfix.simulator.paint`); the noise model
(:mod:`depthfix.simulator.noise`) then turns the exact depth into the
camera's, and ``blur_px`` (:mod:`depthfix.simulator.blur`) blurs it laterally
afterwards as a camera's spatial filter does. Randomness comes from ``numpy.random.default_rng(seed)`` only, so a
seed gives identical files.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from depthfix import __version__
from depthfix.atomic import atomic_directory, check_target
from depthfix.bounds import check_int, check_number
from depthfix.bundle import FIXTURE_FILE, Bundle, load_bundle
from depthfix.capture import Capture, write_capture
from depthfix.errors import DepthfixError
from depthfix.hashing import sha256_file
from depthfix.limits import DEFAULT_LIMITS, Limits
from depthfix.pose import Pose, Truth
from depthfix.progress import ProgressLike, progress_bar
from depthfix.raycast import cast_pixels
from depthfix.sequence import Frame, SequenceWriter
from depthfix.simulator.blur import DepthBlur
from depthfix.simulator.cameras import CameraModel, load_camera
from depthfix.simulator.framing import check_view
from depthfix.simulator.info import simulated_info
from depthfix.simulator.noise import NoiseModel, Rendering, parse_noise
from depthfix.simulator.paint import Lighting, MarkerSticker, marker_stickers, render_color, to_uint8
from depthfix.simulator.pose import Placement, camera_pose
from depthfix.simulator.scene import Scene, SceneLayout, build_scene

__all__ = ["DEFAULT_DEPTH_SCALE", "MAX_DEPTH_SCALE", "Setup", "check_camera_size", "prepare", "render",
           "render_capture", "simulate"]

DEFAULT_DEPTH_SCALE = 0.0001
MAX_DEPTH_SCALE = 0.01
MAX_SEED = 2**63 - 1

_SCENES: weakref.WeakKeyDictionary[Bundle, tuple[SceneLayout, Scene, list[MarkerSticker]]] = (
    weakref.WeakKeyDictionary())


@dataclass(frozen=True, eq=False)
class Setup:
    """Everything a capture is rendered from, checked once (see :func:`prepare`).

    Attributes
    ----------
    bundle : Bundle
    camera : CameraModel
    noise : NoiseModel
    placement : Placement
    pose : Pose
        The output frame's true pose.
    scene : Scene
    stickers : list of MarkerSticker
    depth_scale : float
        Metres per depth unit.
    blur : DepthBlur
        The lateral blur applied after the noise model (none by default).
    """

    bundle: Bundle
    camera: CameraModel
    noise: NoiseModel
    placement: Placement
    pose: Pose
    scene: Scene
    stickers: list[MarkerSticker]
    depth_scale: float
    blur: DepthBlur = field(default_factory=DepthBlur)

    def record(self, seed: int) -> dict[str, Any]:
        """What ``truth.json`` records beside the pose (``blur`` only when there is one)."""
        blur = {"blur": self.blur.to_json()} if self.blur.sigma_px > 0 else {}
        return {**blur, "camera": self.camera.to_json(), "noise": self.noise.to_json(), "seed": int(seed),
                "placement": self.placement.to_json(), "depth_scale": self.depth_scale,
                "bundle": {"name": self.bundle.name,
                           "fixture_sha256": sha256_file(self.bundle.root / FIXTURE_FILE)},
                "simulator": {"name": "depthfix.simulator", "version": __version__}}


def _scene_for(bundle: Bundle, layout: SceneLayout) -> tuple[Scene, list[MarkerSticker]]:
    cached = _SCENES.get(bundle)
    if cached is not None and cached[0] == layout:
        return cached[1], cached[2]
    try:
        scene = build_scene(bundle, layout)
        stickers = marker_stickers(bundle)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise DepthfixError(f"bundle {bundle.root} is malformed: {exc!r}",
                            hint="regenerate it with depthfix generate") from None
    if not stickers:
        raise DepthfixError(f"bundle {bundle.root} has no markers", hint="regenerate it with depthfix generate")
    _SCENES[bundle] = (layout, scene, stickers)
    return scene, stickers


def check_camera_size(camera: CameraModel, limits: Limits) -> None:
    """Refuse a camera larger than ``limits.max_camera_pixels``, before anything is allocated."""
    if camera.pixels > limits.max_camera_pixels:
        raise DepthfixError(f"camera {camera.name} is {camera.width}x{camera.height} = {camera.pixels:,} pixels; "
                            f"the simulator renders at most {limits.max_camera_pixels:,}",
                            hint="use a smaller width and height (rendering needs about 1 kB of memory per pixel)")


def prepare(bundle: Bundle | str | Path, camera: str | Path | CameraModel = "D415",
            placement: Placement | None = None, noise: str | NoiseModel = "none",
            depth_scale: float = DEFAULT_DEPTH_SCALE, layout: SceneLayout | None = None,
            limits: Limits = DEFAULT_LIMITS, blur_px: float = 0.0) -> Setup:
    """Check everything a capture needs and build its scene (nothing is rendered).

    Parameters
    ----------
    bundle : Bundle or path
    camera : str, path or CameraModel
        A preset name or camera JSON file.
    placement : Placement, optional
        Default: 610 mm, frontal.
    noise : str or NoiseModel
    depth_scale : float
        Metres per depth unit, above 0 and at most :data:`MAX_DEPTH_SCALE`.
    layout : SceneLayout, optional
    limits : Limits
        ``max_camera_pixels``.
    blur_px : float, pixels
        Lateral Gaussian blur of the depth after the noise model
        (:mod:`depthfix.simulator.blur`), 0 to 50.

    Raises
    ------
    DepthfixError
        For a malformed bundle, an unknown or oversized camera, a bad noise
        model, blur or depth scale, a noise model the camera's kind cannot have, or
        a placement that puts the camera inside the fixture or the fixture
        outside the view.
    """
    cam = load_camera(camera)
    check_camera_size(cam, limits)
    model = parse_noise(noise)
    model.check_camera(cam)
    scale = check_number("depth_scale", depth_scale, low=0.0, high=MAX_DEPTH_SCALE, low_open=True,
                         hint="use 0.0001 (default) or 0.001 (RealSense)")
    blur = DepthBlur(blur_px)
    placement = placement or Placement()
    b = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
    try:
        _ = b.reference, b.markers, b.front_z_mm, b.roi_mm
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise DepthfixError(f"bundle {b.root} is malformed: {exc!r}",
                            hint="regenerate it with depthfix generate") from None
    scene, stickers = _scene_for(b, layout or SceneLayout())
    pose = camera_pose(placement, b.front_z_mm)
    check_view(b, cam, pose, stickers, depth_range=model.uses_depth_range, scene=scene)
    return Setup(bundle=b, camera=cam, noise=model, placement=placement, pose=pose, scene=scene,
                 stickers=stickers, depth_scale=scale, blur=blur)


def render(setup: Setup, seed: int, lighting: Lighting) -> Capture:
    """Render one capture of a :class:`Setup` with a seed (depth not yet quantised)."""
    rng = np.random.default_rng(seed)
    intr = setup.camera.intrinsics(setup.depth_scale)
    cast = cast_pixels(setup.scene.mesh, intr, setup.pose)
    linear = render_color(setup.scene, setup.stickers, cast, lighting)
    color = to_uint8(linear, rng, lighting.color_noise_dn, gamma=lighting.gamma)
    del linear
    rendering = Rendering(scene=setup.scene, stickers=setup.stickers, camera=setup.camera, lighting=lighting,
                          cast=cast)
    depth = setup.blur.apply(setup.noise.apply(rendering, rng))
    # A real camera reports no data beyond what its 16-bit depth format holds (a stereo matcher's
    # near-zero disparities land there); keep such pixels empty rather than fail to write them.
    representable_mm = np.iinfo(np.uint16).max * setup.depth_scale * 1000.0
    with np.errstate(invalid="ignore"):
        depth = np.where((depth > 0) & (depth <= representable_mm), depth, np.nan)
    return Capture(color=color, depth_mm=depth, intrinsics=intr, truth=Truth(setup.pose, setup.record(seed)))


def _placement(distance_mm: float, tilt_x_deg: float, tilt_y_deg: float,
               shift_mm: tuple[float, float] | float) -> Placement:
    if isinstance(shift_mm, int | float) and not isinstance(shift_mm, bool):
        shift_mm = (shift_mm, 0.0)
    return Placement(distance_mm=distance_mm, tilt_x_deg=tilt_x_deg, tilt_y_deg=tilt_y_deg,
                     shift_mm=shift_mm)  # type: ignore[arg-type]


def render_capture(bundle: Bundle | str | Path, *, camera: str | Path | CameraModel = "D415",
                   distance_mm: float = 610.0, tilt_x_deg: float = 0.0, tilt_y_deg: float = 0.0,
                   shift_mm: tuple[float, float] | float = (0.0, 0.0), noise: str | NoiseModel = "none",
                   seed: int = 0, depth_scale: float = DEFAULT_DEPTH_SCALE,
                   layout: SceneLayout | None = None, lighting: Lighting | None = None,
                   limits: Limits = DEFAULT_LIMITS, blur_px: float = 0.0) -> Capture:
    """Render one synthetic capture in memory.

    Parameters
    ----------
    bundle : Bundle or path
        The bundle (or its folder).
    camera : str, path or CameraModel
        A preset (:data:`~depthfix.simulator.cameras.PRESETS`) or camera JSON file.
    distance_mm : float, mm
        Camera centre to the backplate's front face, along the optical axis.
    tilt_x_deg, tilt_y_deg : float, degrees
        Turns of the camera about its aim point (see :mod:`~depthfix.simulator.pose`).
    shift_mm : (2,) float or float, mm
        The aim point's x and y on the front face (a single number is x).
    noise : str or NoiseModel
        A :data:`~depthfix.simulator.noise.NOISE_MODELS` model (``gaussian:SIGMA_MM``...).
    seed : int
        Seed of ``numpy.random.default_rng``, 0 or more.
    depth_scale : float
        Metres per depth unit recorded in the intrinsics.
    layout : SceneLayout, optional
        Wall and table placement.
    lighting : Lighting, optional
        Room light and colour sensor noise.
    limits : Limits
        ``max_camera_pixels``.
    blur_px : float, pixels
        Lateral Gaussian blur of the depth after the noise, normalised over
        valid pixels (:mod:`depthfix.simulator.blur`); 0 for none.

    Returns
    -------
    Capture
        ``depth_mm`` is not quantised (``write_capture`` quantises it);
        ``truth`` holds what ``truth.json`` will.

    Raises
    ------
    DepthfixError
        See :func:`prepare`; a bad seed.
    """
    seed = check_int("seed", seed, low=0, high=MAX_SEED)
    setup = prepare(bundle, camera, _placement(distance_mm, tilt_x_deg, tilt_y_deg, shift_mm), noise, depth_scale,
                    layout, limits, blur_px)
    return render(setup, seed, lighting or Lighting())


def simulate(bundle: Bundle | str | Path, out_dir: str | Path, *, camera: str | Path | CameraModel = "D415",
             distance_mm: float = 610.0, tilt_x_deg: float = 0.0, tilt_y_deg: float = 0.0,
             shift_mm: tuple[float, float] | float = (0.0, 0.0), noise: str | NoiseModel = "none",
             n: int = 1, seed: int = 0, depth_scale: float = DEFAULT_DEPTH_SCALE,
             force: bool = False, sequence: bool = False, limits: Limits = DEFAULT_LIMITS,
             blur_px: float = 0.0, progress: ProgressLike = False) -> list[Path]:
    """Render ``n`` captures and write them atomically.

    Parameters
    ----------
    bundle, camera, distance_mm, tilt_x_deg, tilt_y_deg, shift_mm, noise, depth_scale, limits, blur_px
        As for :func:`render_capture`.
    out_dir : path
        Without ``sequence``: with ``n == 1`` the capture folder itself,
        otherwise a folder holding ``000/``, ``001/``... With ``sequence``:
        one sequence capture of ``n`` frames. Written whole or not at all.
    n : int
        Number of captures or frames, 1 to ``limits.max_frames``; capture
        ``i`` uses seed ``seed + i``.
    seed : int
        0 or more.
    force : bool
        Replace an existing ``out_dir`` that depthfix wrote.
    sequence : bool
        Write one sequence capture (``capture.json``, ``frames/000000/``...):
        ``n`` frames of the same pose, a ``truth.json`` per frame.
    progress : bool or callable
        Report each capture (or frame) rendered (:mod:`depthfix.progress`).

    Returns
    -------
    list of Path
        The capture folders written (one, the sequence, with ``sequence``).

    Raises
    ------
    DepthfixError
        For bad options (nothing is written), or an existing ``out_dir``
        without ``force``.
    """
    n = check_int("n", n, low=1, high=limits.max_frames)
    seed = check_int("seed", seed, low=0, high=MAX_SEED - n)
    out = Path(out_dir)
    check_target(out, force, [bundle.root if isinstance(bundle, Bundle) else bundle])
    setup = prepare(bundle, camera, _placement(distance_mm, tilt_x_deg, tilt_y_deg, shift_mm), noise, depth_scale,
                    None, limits, blur_px)
    lighting = Lighting()
    folders = [out] if (n == 1 or sequence) else [out / f"{i:03d}" for i in range(n)]
    bar = progress_bar(progress, n, "simulate", "frame" if sequence else "capture")
    with bar, atomic_directory(out, force=force, inputs=[setup.bundle.root], kind="capture") as tmp:
        writer = SequenceWriter(tmp, setup.camera.intrinsics(setup.depth_scale), simulated_info(setup.record(seed), n),
                                selection={"start": 0, "every": 1, "frames": n}, limits=limits) if sequence else None
        for i in range(n):
            cap = render(setup, seed + i, lighting)
            assert cap.depth_mm is not None
            if not np.isfinite(cap.depth_mm).any():
                raise DepthfixError(f"capture {i} has no valid depth at all",
                                    hint="check --distance against the camera's depth range")
            if writer is not None:
                writer.add(Frame(cap.color, _depth_units(cap.depth_mm, setup.depth_scale),
                                 timestamp_s=i / setup.camera.fps, index=i, metadata={"seed": seed + i},
                                 truth=cap.truth))
            else:
                dest = tmp if n == 1 else tmp / f"{i:03d}"
                dest.mkdir(exist_ok=True)
                write_capture(dest, cap.color, cap.depth_mm, cap.intrinsics, cap.truth)
            bar.update()
        if writer is not None:
            writer.close()
    return folders


def _depth_units(depth_mm: np.ndarray, depth_scale: float) -> np.ndarray:
    """Depth in mm to the 16-bit units of ``depth.png`` (0 = no data), rounded as :func:`write_capture` does.

    :func:`render` keeps depth within the 16-bit range, so the cast cannot wrap.
    """
    return np.rint(np.nan_to_num(depth_mm, nan=0.0) / (depth_scale * 1000.0)).astype(np.uint16)
