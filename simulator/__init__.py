"""depthfix.simulator: synthetic captures of any bundle, with known ground truth."""
