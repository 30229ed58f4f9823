"""Seeing the estimates: rerun recordings (:mod:`~iscr_fusion.viz.rerun_log`: backbone, covariance
ellipsoids, time series) and PNG plots (:mod:`~iscr_fusion.viz.plots`)."""
