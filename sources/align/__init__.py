"""depthfix.sources.align: depth aligned to the colour camera, for the sources that bring it unaligned.

- :mod:`~depthfix.sources.align.reproject`: depth reprojected into the colour camera with both lens
  models and the extrinsic (:mod:`~depthfix.sources.align.splat`,
  :mod:`~depthfix.sources.align.tangents` and :mod:`~depthfix.sources.align.medians` hold its numba passes);
- :mod:`~depthfix.sources.align.rsalign` and :mod:`~depthfix.sources.align.rosalign`: the RealSense and
  ROS recordings' calibrations turned into that alignment;
- :mod:`~depthfix.sources.align.ahead`: aligning the next frames in a thread while one is written.
"""

__all__: list[str] = []
