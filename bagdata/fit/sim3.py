"""Moved to :mod:`bagtrain.fit.sim3` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagtrain.fit.sim3")
