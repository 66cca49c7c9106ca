"""Moved to :mod:`bagtrain.cli.dress` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagtrain.cli.dress")
