"""gtsam factors for iscr-fusion: measurement (strings, tendons, encoders), process, prior.

Every measurement factor is a ``gtsam.CustomFactor`` whose error and analytic Jacobian come
from the shared measurement models of :mod:`iscr_fusion.models` (the EKF calls the same
models): one vector-valued factor per segment (or for all encoders) per message, over any
subset of its sensors.  The tendon factor reads the tendon biases from the same state vector
(the estimation state ``x = [q, qdot, b]`` holds them when biases are enabled).
"""

from __future__ import annotations

from .measurement import encoder_factor, measurement_factor, noise_model, string_factor, tendon_factor
from .process import direction_prior_factor, prior_factor, process_factor

__all__ = ["direction_prior_factor", "encoder_factor", "measurement_factor", "noise_model", "prior_factor",
           "process_factor", "string_factor", "tendon_factor"]
