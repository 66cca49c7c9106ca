"""Moved to :mod:`bagtrain.cli.generate` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagtrain.cli.generate")
