"""depthfix.evaluator.metrology: the figures beyond a frame's depth-quality metrics, each with its uncertainty.

- :mod:`~depthfix.evaluator.metrology.stage`: the metrology stage of an evaluation (colour-only pose,
  absolute accuracy, DQT plane metrics, feature fits), :class:`Metrology`;
- :mod:`~depthfix.evaluator.metrology.poseuncertainty`: the colour-only pose's own uncertainty;
- :mod:`~depthfix.evaluator.metrology.absolute`: depth against a pose that depth does not enter (the pixels
  it compares under that pose: :mod:`~depthfix.evaluator.metrology.rangegeometry`);
- :mod:`~depthfix.evaluator.metrology.fits` (its solver :mod:`~depthfix.evaluator.metrology.fitsolver`) and
  :mod:`~depthfix.evaluator.metrology.featurefits`: VDI/VDE 2634 part 2 fits and figures (PS, PF, SD, F);
- :mod:`~depthfix.evaluator.metrology.dqt`, :mod:`~depthfix.evaluator.metrology.dqttool`,
  :mod:`~depthfix.evaluator.metrology.introsort` and :mod:`~depthfix.evaluator.metrology.flatplane`:
  the RealSense Depth Quality Tool's plane metrics, exact and as the tool prints them;
- :mod:`~depthfix.evaluator.metrology.temporal`: temporal noise of a sequence;
- :mod:`~depthfix.evaluator.metrology.resolution`: the depth MTF on a 3D Siemens star.
"""

__all__: list[str] = []
