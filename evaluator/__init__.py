"""depthfix.evaluator: measure a capture against its bundle."""
