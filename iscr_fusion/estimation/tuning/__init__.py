"""Noise tuning (``iscr-fusion tune``), one job per module; the driver is :func:`iscr_fusion.estimation.tune.tune`.

* :mod:`.parameters`: the noise-parameter model (which sigmas a scale multiplies, its bound, the
  state and sensor-group scales of a vector of log-scales);
* :mod:`.objective`: the linearised innovation log-likelihood and its optimisers (Fisher scoring,
  EM, L-BFGS-B);
* :mod:`.uncertainty`: the parameters' standard deviations (Fisher information), one-sided limits
  and undetermined parameters;
* :mod:`.edits`: the description values a tuning changes, as typed edits, and a description with
  edits applied (``io.descriptions`` writes them into the YAML file);
* :mod:`.result`: the result as plain typed data.

Formatting the result (terminal summary, JSON, the notes that name command-line flags) is the
command line's job (``cli/tuning.py``).
"""
