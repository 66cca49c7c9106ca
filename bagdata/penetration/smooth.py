"""Moved to :mod:`bagtrain.penetration.smooth` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagtrain.penetration.smooth")
