"""The one version string of e2data (pyproject.toml reads it; the store records it). A leaf: imports nothing."""

__version__ = "0.1.0"
