"""Simulated recordings: scenarios (loads and motions), the Cosserat-rod truth, sensor readings.

Writing a simulation as a bag is :func:`iscr_fusion.io.writer.write_simulation`.
"""

from __future__ import annotations

from .scenario import Scenario
from .simulate import Simulation, simulate

__all__ = ["Scenario", "Simulation", "simulate"]
