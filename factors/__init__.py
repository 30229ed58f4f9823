"""gtsam factors of the smoother: measurement (strings, tendons, encoders), process, priors.

Every factor is a ``gtsam.CustomFactor`` with a unit noise model whose error and Jacobians are
the whitened residual rows of :mod:`iscr_fusion.estimation.factor_rows` for one state (the
batched smoother evaluates the same functions for every state at once); the measurement rows
come from the shared sensor models of :mod:`iscr_fusion.estimation.models` (the EKF calls the
same models): one vector-valued factor per segment (or for all encoders) per message, over any
subset of its sensors.  The tendon factor reads the tendon biases from the same state vector
(the estimation state ``x = [q, qdot, b]`` holds them when biases are enabled).
"""

from __future__ import annotations

from .measurement import measurement_factor
from .process import conditioning_factor, prior_factor, process_factor

__all__ = ["conditioning_factor", "measurement_factor", "prior_factor", "process_factor"]
