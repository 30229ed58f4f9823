"""Bags in and out (``datasets/README.md`` sections 3 and 4): the names of
:mod:`~iscr_fusion.io.reader` (a recording held whole, estimate bags read back),
:mod:`~iscr_fusion.io.stream` (a recording streamed), :mod:`~iscr_fusion.io.writer` (estimate
bags, simulated recordings) and :mod:`~iscr_fusion.io.messages` in one place, for code that
imports them from here."""

from __future__ import annotations

from ..conventions import SIMULATED_LATENCY_NS
from .messages import EstimateEncoder, MessageBuilder
from .reader import (
    BagQuery,
    CustomStrings,
    EstimateBag,
    Recording,
    SensorCounts,
    read_estimates,
    read_for_robot,
    read_recording,
)
from .stream import REORDER_WINDOW, MeasurementStream, stream_for_robot
from .writer import (
    ROS2_BAG_VERSION,
    WRITE_CHUNK,
    BagWriter,
    SimulatedRecording,
    write_estimates,
    write_simulation,
)

__all__ = ["REORDER_WINDOW", "ROS2_BAG_VERSION", "SIMULATED_LATENCY_NS", "WRITE_CHUNK", "BagQuery", "BagWriter",
           "CustomStrings", "EstimateBag", "EstimateEncoder", "MeasurementStream", "MessageBuilder", "Recording",
           "SensorCounts", "SimulatedRecording", "read_estimates", "read_for_robot", "read_recording",
           "stream_for_robot", "write_estimates", "write_simulation"]
