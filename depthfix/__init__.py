"""depthfix: depth quality of RGBD cameras at close range, against 3D-printed fixtures.

The library is split by role:

- :mod:`depthfix.generator` builds fixture bundles from definitions;
- :mod:`depthfix.simulator` renders synthetic captures of a bundle;
- :mod:`depthfix.evaluator` measures a capture against its bundle.

This package holds what they share: the bundle reader, the capture format,
intrinsics, the tolerance object and the error type. Names are imported on
first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from depthfix.lazy import lazy_exports

__version__ = "0.1.0"

if TYPE_CHECKING:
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

__getattr__, __dir__ = lazy_exports(__name__, {
    "Bundle": "depthfix.bundle", "load_bundle": "depthfix.bundle",
    "Intrinsics": "depthfix.camera", "load_intrinsics": "depthfix.camera",
    "Capture": "depthfix.capture", "read_capture": "depthfix.capture", "write_capture": "depthfix.capture",
    "DepthfixError": "depthfix.errors",
    "DEFAULT_TOLERANCES": "depthfix.tolerances", "Tolerances": "depthfix.tolerances",
})
