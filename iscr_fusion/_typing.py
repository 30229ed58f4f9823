"""Typing helpers shared by every subpackage."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
"""A float64 numpy array (any shape); shapes and units are given where it is used."""

IntArray = NDArray[np.int64]
"""An int64 numpy array (indices, integer-nanosecond stamps)."""
