"""colonverify's version: the one place it is written (``colonverify.__version__`` hands it on).

Stamped into what outlives a run (sidecars, export certificates, the results store's engine versions),
so a new release is told apart from the old one's results.
"""

__version__ = "0.2.0"
