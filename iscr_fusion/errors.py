"""Exception classes of iscr-fusion.  The CLI turns each into one error line and exit status 2."""

from __future__ import annotations


class IscrFusionError(Exception):
    """Base class of every error caused by bad input (a file, a flag, a description)."""


class BagError(IscrFusionError):
    """A bag cannot be read or written (missing, damaged, wrong topics, existing output)."""


class ScenarioError(IscrFusionError):
    """A scenario file is invalid."""
