"""colonverify's version, the one place it is written: stamped into sidecars, certificates and the store."""

__version__ = "0.3.0"
"""0.3.0: verdicts of 0.2 are not reused (stored results are keyed by version): five wrong holds fixed
(float64 constant folds, TorchScript in-place promotion / state mutation / float literals, onnxruntime's
extended fusions), and the compatibility options removed."""
