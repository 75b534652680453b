"""depthfix.generator: fixture definitions to fabrication bundles."""
