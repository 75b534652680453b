"""depthfix: depth quality of RGBD cameras at close range, against 3D-printed fixtures.

The library is split by role:

- :mod:`depthfix.generator` builds fixture bundles from definitions;
- :mod:`depthfix.simulator` renders synthetic captures of a bundle;
- :mod:`depthfix.evaluator` measures a capture against its bundle.

This package holds what they share: the bundle reader, the capture format,
intrinsics, the tolerance object and the error type.
"""

from __future__ import annotations

__version__ = "0.1.0"

from depthfix.bundle import Bundle, load_bundle
from depthfix.camera import Intrinsics, load_intrinsics
from depthfix.capture import Capture, read_capture, write_capture
from depthfix.errors import DepthfixError
from depthfix.tolerances import DEFAULT_TOLERANCES, Tolerances

__all__ = [
    "DEFAULT_TOLERANCES",
    "Bundle",
    "Capture",
    "DepthfixError",
    "Intrinsics",
    "Tolerances",
    "__version__",
    "load_bundle",
    "load_intrinsics",
    "read_capture",
    "write_capture",
]
