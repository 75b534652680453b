"""depthfix.evaluator.references: what an evaluation measures against, and the distances to it.

- :mod:`~depthfix.evaluator.references.loading`: the nominal bundle, an as-built file or a scan of the
  print, chosen and loaded (:class:`References`);
- :mod:`~depthfix.evaluator.references.asbuilt` and :mod:`~depthfix.evaluator.references.scan`: the
  as-built and the scanned references;
- :mod:`~depthfix.evaluator.references.analytic` and :mod:`~depthfix.evaluator.references.surfaces`:
  the closed-form features and which of their points are real surface;
- :mod:`~depthfix.evaluator.references.distance` (with :mod:`~depthfix.evaluator.references.cells`):
  signed distances from the registered points to the reference.
"""

__all__: list[str] = []
