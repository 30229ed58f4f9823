"""What ``tune`` found, as plain typed data: statuses, per-parameter outcomes, per-motion fits, edits.

Nothing here computes or formats: :mod:`iscr_fusion.estimation.tune` builds these objects and the
command line (``cli/tuning.py``) words them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Literal

from ..._typing import Array, IntArray
from .parameters import NoiseParameter

if TYPE_CHECKING:
    from ...kinematics.robot import Robot
    from ..weak import WeakDirection

Method = Literal["scoring", "lbfgs", "em"]
"""How ``tune`` maximises the likelihood: Fisher scoring, L-BFGS-B, or EM with the smoother
(``conventions.TUNE_METHODS`` lists the same names for the command line)."""


class Status(Enum):
    """A parameter's outcome (its value is the word the summary and the JSON output print)."""

    TUNED = "tuned"
    """Set at its maximum-likelihood value (with the weak prior)."""
    AT_BOUND = "at bound"
    """Set at ``BOUND`` times (or ``1 / BOUND`` times) its hand-set value: the recording asks for more."""
    BOUNDED = "bounded"
    """The recording bounds it from one side only: set at its one-sided limit."""
    NOT_DETERMINED = "not determined"
    """The likelihood is flat either way: left at its hand-set value."""
    NO_INFORMATION = "no information"
    """No reading of the recording depends on it: left at its hand-set value."""

    @property
    def changed(self) -> bool:
        """Whether the tuned value replaces the hand-set one (tuned, at bound, bounded)."""
        return self in (Status.TUNED, Status.AT_BOUND, Status.BOUNDED)


class Reason(Enum):
    """Why a parameter has its :class:`Status` (``cli/tuning.py`` words it)."""

    FIT = "fit"
    """Tuned: the likelihood determines it."""
    ABOVE_BOUND = "above bound"
    """At bound: the recording asks for more than ``BOUND`` times the hand-set value."""
    BELOW_BOUND = "below bound"
    """At bound: the recording asks for less than ``1 / BOUND`` times the hand-set value."""
    BOUNDED_ABOVE = "bounded above"
    """Bounded: the likelihood falls above and is flat below; set at its upper one-sided limit."""
    BOUNDED_BELOW = "bounded below"
    """Bounded: the likelihood falls below and is flat above; set at its lower one-sided limit."""
    FLAT = "flat"
    """Not determined: a factor ``e`` either way lowers the likelihood by less than ``LR_THRESHOLD``."""
    NO_READINGS = "no readings"
    """No information: the recording has none of the readings that depend on it (``missing``)."""
    NOT_ESTIMATED = "not estimated"
    """No information: the estimator has no state it scales (tendon biases without ``tendon_bias``)."""

    @property
    def status(self) -> Status:
        """The status this reason gives."""
        return _STATUS[self]


_STATUS = {Reason.FIT: Status.TUNED, Reason.ABOVE_BOUND: Status.AT_BOUND, Reason.BELOW_BOUND: Status.AT_BOUND,
           Reason.BOUNDED_ABOVE: Status.BOUNDED, Reason.BOUNDED_BELOW: Status.BOUNDED,
           Reason.FLAT: Status.NOT_DETERMINED, Reason.NO_READINGS: Status.NO_INFORMATION,
           Reason.NOT_ESTIMATED: Status.NO_INFORMATION}
"""The status each reason gives (:attr:`Reason.status`)."""


@dataclass(frozen=True, eq=False)
class ParameterResult:
    """One parameter's outcome.

    Parameters
    ----------
    parameter : NoiseParameter
        The scale it is about.
    scale : float
        The factor on the hand-set sigmas (1 when left unchanged).
    std : float
        Standard deviation of the log-scale ``u = log(scale)``, i.e. the relative standard deviation
        of the sigmas (inf when the likelihood does not determine it).
    reason : Reason
        Why it has its status (:attr:`status`).
    missing : str
        With :attr:`Reason.NO_READINGS`: the readings the recording lacks (``encoder readings of j1``).
    """

    parameter: NoiseParameter
    scale: float
    std: float
    reason: Reason
    missing: str = ""

    @property
    def status(self) -> Status:
        """Tuned, at bound, bounded, not determined or no information."""
        return self.reason.status

    @property
    def before(self) -> Array:
        """The hand-set sigmas, shape (k,), in :attr:`NoiseParameter.unit`."""
        return self.parameter.sigmas

    @property
    def after(self) -> Array:
        """The tuned sigmas ``scale * before``, shape (k,)."""
        out: Array = self.parameter.sigmas * self.scale
        return out


@dataclass(frozen=True, eq=False)
class MotionFit:
    """The optimum under one motion model.

    Parameters
    ----------
    motion : str
        ``random_walk`` or ``constant_velocity``.
    loglik_before : float
        The innovation log-likelihood at the hand-set noise (NaN for the model not given).
    loglik : float
        The log-likelihood at the optimum (the EKF re-run there).
    u : Array
        The optimised log-scales, shape (p,), in the order of that fit's parameters.
    passes : int
        EKF passes (re-linearisations) of the fit.
    evaluations : int
        Evaluations of the linearised likelihood (value, gradient or smoother statistics).
    """

    motion: str
    loglik_before: float
    loglik: float
    u: Array
    passes: int
    evaluations: int


@dataclass(frozen=True)
class DescriptionEdit:
    """One value of a robot description set anew.

    Parameters
    ----------
    name : str
        The entry: a chain element (joint or segment), a string or tendon (for ``sigma`` and
        ``bias_sigma``), or ``""`` for the description's top level (``motion``).
    key : str
        The key set (``process_sigma``, ``sigma``, ``motion``, ...).
    value : float or tuple of float or str
        The new value (a segment's ``process_sigma`` and ``prior_sigma`` are 3-tuples, ``modes`` a
        3-tuple of ints, ``motion`` a string), in the description's units.
    """

    name: str
    key: str
    value: float | tuple[float, ...] | str


@dataclass(frozen=True, eq=False, kw_only=True)
class TuneResult:
    """Everything ``tune`` found.

    Parameters
    ----------
    robot : Robot
        The hand-set robot.
    tuned_robot : Robot
        The robot with the tuned noise and motion model (``robot`` with :attr:`edits` applied).
    edits : list of DescriptionEdit
        Every description value that changed (the written statuses, and ``motion``).
    motion_before, motion : str
        The hand-set motion model and the one chosen.
    motion_tuned : bool
        Whether both motion models were fitted (``"motion"`` among the tuned parameters).
    tendon_bias : bool
        Whether tendon biases were estimated.
    method : Method
        The optimiser.
    params : list of ParameterResult
        Every parameter: fitted ones in description order, then those no reading depends on.
    fits : dict of str to MotionFit
        Each fitted motion model's optimum.
    loglik_before, loglik_after : float
        The innovation log-likelihood at the hand-set and at the tuned noise (over the same readings).
    group_names : list of str
        The sensor groups (``seg1 strings``, ``encoders``, ...).
    nis_before, nis_after : Array
        Mean NIS per degree of freedom of each group, shape (G,), hand-set and tuned.
    dof : IntArray
        Readings of each group, shape (G,).
    readings : int
        Readings of the recording.
    rejected, rejected_hand_set : int
        Readings the gate rejected at the tuned noise (left out of both likelihoods) and at the
        hand-set noise.
    weak : list of WeakDirection
        The weakly observable directions at the mean tuned state.
    elapsed_s : float
        Wall time of the tuning [s].
    """

    robot: Robot
    tuned_robot: Robot
    edits: list[DescriptionEdit]
    motion_before: str
    motion: str
    motion_tuned: bool
    tendon_bias: bool
    method: Method
    params: list[ParameterResult]
    fits: dict[str, MotionFit]
    loglik_before: float
    loglik_after: float
    group_names: list[str]
    nis_before: Array
    nis_after: Array
    dof: IntArray
    readings: int
    rejected: int
    rejected_hand_set: int
    weak: list[WeakDirection]
    elapsed_s: float

