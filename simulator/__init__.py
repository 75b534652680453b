"""depthfix.simulator: synthetic captures of any bundle, with known ground truth.

>>> from depthfix.simulator import render_capture, simulate
>>> cap = render_capture("out/vertical-cylinders", camera="D415", noise="stereo")  # doctest: +SKIP
>>> simulate("out/vertical-cylinders", "captures/v610", n=3)  # doctest: +SKIP
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from depthfix.lazy import lazy_exports

if TYPE_CHECKING:
    from depthfix.simulator.cameras import PRESETS, CameraModel, load_camera
    from depthfix.simulator.noise import GaussianNoise, NoNoise, SgbmNoise, StereoNoise, parse_noise
    from depthfix.simulator.pipeline import DEFAULT_DEPTH_SCALE, render_capture, simulate
    from depthfix.simulator.pose import Placement, camera_pose
    from depthfix.simulator.scene import SceneLayout

__all__ = [
    "DEFAULT_DEPTH_SCALE",
    "PRESETS",
    "CameraModel",
    "GaussianNoise",
    "NoNoise",
    "Placement",
    "SceneLayout",
    "SgbmNoise",
    "StereoNoise",
    "camera_pose",
    "load_camera",
    "parse_noise",
    "render_capture",
    "simulate",
]

__getattr__, __dir__ = lazy_exports(__name__, {
    "PRESETS": "depthfix.simulator.cameras",
    "CameraModel": "depthfix.simulator.cameras",
    "load_camera": "depthfix.simulator.cameras",
    "GaussianNoise": "depthfix.simulator.noise",
    "NoNoise": "depthfix.simulator.noise",
    "SgbmNoise": "depthfix.simulator.noise",
    "StereoNoise": "depthfix.simulator.noise",
    "parse_noise": "depthfix.simulator.noise",
    "Placement": "depthfix.simulator.pose",
    "camera_pose": "depthfix.simulator.pose",
    "SceneLayout": "depthfix.simulator.scene",
    "DEFAULT_DEPTH_SCALE": "depthfix.simulator.pipeline",
    "render_capture": "depthfix.simulator.pipeline",
    "simulate": "depthfix.simulator.pipeline",
})
