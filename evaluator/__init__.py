"""depthfix.evaluator: measure a capture against its bundle.

The stages, each callable on its own:

- :func:`load` a capture (folder, sequence or published layout) and its bundle;
- :func:`detect_markers` finds the bundle's markers;
- :func:`corner_points` in 3D and :func:`register` the fixture to the camera
  (a :class:`RegistrationResult`);
- :func:`crop` the registered cloud to the pattern (:func:`crop_box` gives the box);
- :func:`signed_distances` to the reference mesh, :func:`check_pattern` that
  the capture shows this bundle's pattern, and :func:`measure` the
  :class:`Metrics`;
- or all at once: :func:`evaluate` gives a :class:`Result`, and
  :func:`write_result` writes ``result.json`` and ``errors.ply``.
- frame after frame (a recording, a camera): :class:`FrameEvaluator`, the
  engine :func:`evaluate` and ``depthfix live`` run, prepared once, gives one
  :class:`Result` a frame (or raises :class:`FrameRefused` naming the stage).
"""

from __future__ import annotations

from depthfix.lazy import attach_package

__getattr__, __dir__, __all__ = attach_package(__name__, __file__, "depthfix.evaluator")
