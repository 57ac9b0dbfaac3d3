"""Bottom layer: the input-error type, atomic file output, result-file reading, provenance and the
report helpers every other layer may use. Imports nothing else from ``study``."""
