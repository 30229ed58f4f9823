"""Evaluation: observability of a sensor design, accuracy metrics against the truth, consistency
statistics (NIS/NEES against their chi-square bands).  Pure maths: reading bags and plotting
happen in :mod:`iscr_fusion.io`, :mod:`iscr_fusion.viz` and the command line."""
