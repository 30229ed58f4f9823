"""The version of iscr-fusion, in one place (``pyproject.toml`` reads it from here)."""

__version__ = "0.2.0"
