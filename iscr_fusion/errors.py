"""Exception classes of iscr-fusion.

Every error caused by bad input (a file, a flag, a description, a recording) derives from
:class:`IscrFusionError`; the command line turns each into one error line and exit status 2.
"""

from __future__ import annotations


class IscrFusionError(Exception):
    """Base class of every error caused by bad input (a file, a flag, a description)."""


class RobotDescriptionError(IscrFusionError, ValueError):
    """A robot description is invalid; the message names the field."""


class ScenarioError(IscrFusionError):
    """A scenario file is invalid; the message names the field."""


class BagError(IscrFusionError):
    """A bag cannot be read or written (missing, damaged, wrong topics, existing output)."""


class ObservabilityError(IscrFusionError):
    """The readings do not determine the state and no prior was allowed."""


class OutputError(IscrFusionError):
    """An output path cannot be used (exists, is an input, is not writable)."""


class EstimationError(IscrFusionError):
    """The recording does not determine the estimate (for example a marginal covariance of the
    smoother cannot be computed); the message names the state."""
