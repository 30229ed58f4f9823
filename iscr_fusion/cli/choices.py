"""The typed choices of the command line: ``Literal`` types whose values are the flags' choices
(those of :mod:`iscr_fusion.conventions` where it names them), and :func:`one_of`, which narrows a
parsed string to one of them."""

from __future__ import annotations

from typing import Literal, TypeVar

from ..conventions import MOTIONS, STORAGES

Motion = Literal["random_walk", "constant_velocity"]
"""A process model of the estimators (:data:`~iscr_fusion.conventions.MOTIONS`)."""
RobustLoss = Literal["huber", "cauchy"]
"""A robust measurement loss of the smoother (``smooth --robust``)."""
Propagation = Literal["linear", "unscented"]
"""How a state covariance reaches the tip and the backbone (``--propagation``)."""
Storage = Literal["mcap", "sqlite3", "ros1"]
"""A bag storage that can be written (:data:`~iscr_fusion.conventions.STORAGES`)."""

MOTION_CHOICES: tuple[Motion, ...] = ("random_walk", "constant_velocity")
"""The values of :data:`Motion`, in the order of :data:`~iscr_fusion.conventions.MOTIONS`."""
ROBUST_CHOICES: tuple[RobustLoss, ...] = ("huber", "cauchy")
"""The values of :data:`RobustLoss`."""
PROPAGATION_CHOICES: tuple[Propagation, ...] = ("linear", "unscented")
"""The values of :data:`Propagation`."""
STORAGE_CHOICES: tuple[Storage, ...] = ("mcap", "sqlite3", "ros1")
"""The values of :data:`Storage`, in the order of :data:`~iscr_fusion.conventions.STORAGES`."""
if MOTION_CHOICES != MOTIONS or STORAGE_CHOICES != STORAGES:  # one list of names, typed here
    raise ImportError("cli.choices and conventions name different motions or storages")

L = TypeVar("L", bound=str)


def one_of(value: object, allowed: tuple[L, ...], what: str) -> L:
    """``value`` as the member of ``allowed`` it equals (a ``Literal`` type narrowed from a string).

    Raises
    ------
    ValueError
        when it is none of them (argparse's ``choices`` refuse such a flag before; a description's
        value is validated when it is read).
    """
    for a in allowed:
        if value == a:
            return a
    raise ValueError(f"{what} must be one of {', '.join(allowed)}, not {value!r}")


def optional_one_of(value: object, allowed: tuple[L, ...], what: str) -> L | None:
    """:func:`one_of`, with None kept (a flag not given)."""
    return None if value is None else one_of(value, allowed, what)
