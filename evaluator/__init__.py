"""depthfix.evaluator: measure a capture against its bundle.

The stages, each callable on its own:

- :func:`load` a capture (folder or published layout) and its bundle;
- :func:`detect` the bundle's markers (:func:`depthfix.evaluator.markers.detect_markers`);
- :func:`corner_points` in 3D and :func:`register` the fixture to the camera;
- :func:`crop` the registered cloud to the pattern (:func:`crop_box` gives the box);
- :func:`signed_distances` to the reference mesh and :func:`measure` the metrics;
- or all at once: :func:`evaluate`, then :func:`write` ``result.json`` and ``errors.ply``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from depthfix.lazy import lazy_exports

if TYPE_CHECKING:
    from depthfix.evaluator.cloud import PixelCloud
    from depthfix.evaluator.corners import CornerPoints, corner_points
    from depthfix.evaluator.crop import Crop, CropBox, crop, crop_box
    from depthfix.evaluator.distance import Distances, signed_distances
    from depthfix.evaluator.markers import DetectedMarker, Detection
    from depthfix.evaluator.markers import detect_markers as detect
    from depthfix.evaluator.metrics import expected_pixels, measure
    from depthfix.evaluator.pipeline import EvaluateOptions, Inputs, Result, evaluate, load
    from depthfix.evaluator.pipeline import write_result as write
    from depthfix.evaluator.published import read_published
    from depthfix.evaluator.register import Pose, Registration, pnp_pose, register

__all__ = [
    "CornerPoints",
    "Crop",
    "CropBox",
    "DetectedMarker",
    "Detection",
    "Distances",
    "EvaluateOptions",
    "Inputs",
    "PixelCloud",
    "Pose",
    "Registration",
    "Result",
    "corner_points",
    "crop",
    "crop_box",
    "detect",
    "evaluate",
    "expected_pixels",
    "load",
    "measure",
    "pnp_pose",
    "read_published",
    "register",
    "signed_distances",
    "write",
]

__getattr__, __dir__ = lazy_exports(__name__, {
    "PixelCloud": "depthfix.evaluator.cloud",
    "CornerPoints": "depthfix.evaluator.corners",
    "corner_points": "depthfix.evaluator.corners",
    "Crop": "depthfix.evaluator.crop",
    "CropBox": "depthfix.evaluator.crop",
    "crop": "depthfix.evaluator.crop",
    "crop_box": "depthfix.evaluator.crop",
    "Distances": "depthfix.evaluator.distance",
    "signed_distances": "depthfix.evaluator.distance",
    "EvaluateOptions": "depthfix.evaluator.pipeline",
    "Inputs": "depthfix.evaluator.pipeline",
    "Result": "depthfix.evaluator.pipeline",
    "evaluate": "depthfix.evaluator.pipeline",
    "load": "depthfix.evaluator.pipeline",
    "write": ("depthfix.evaluator.pipeline", "write_result"),
    "DetectedMarker": "depthfix.evaluator.markers",
    "Detection": "depthfix.evaluator.markers",
    "detect": ("depthfix.evaluator.markers", "detect_markers"),
    "expected_pixels": "depthfix.evaluator.metrics",
    "measure": "depthfix.evaluator.metrics",
    "read_published": "depthfix.evaluator.published",
    "Pose": "depthfix.evaluator.register",
    "Registration": "depthfix.evaluator.register",
    "pnp_pose": "depthfix.evaluator.register",
    "register": "depthfix.evaluator.register",
})
