"""colonverify's version, the one place it is written: stamped into sidecars, certificates and the store."""

__version__ = "0.2.0"
