"""Moved to :mod:`bagdata.metrics.intersections` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagdata.metrics.intersections")
