"""Analysis of decoded runs: geodesy (:mod:`~gtrac_id.geo`) and smoothing
(:mod:`~gtrac_id.analysis.estimate`); maneuvers and metrics build on them.

The submodules are imported on use (``from gtrac_id.analysis.estimate import smooth_run``):
the decoder imports :mod:`~gtrac_id.geo`, and must not pay for filterpy.
"""

__all__ = ["geo", "estimate"]
