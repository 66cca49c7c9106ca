"""Moved to :mod:`bagtrain.cli.train_mv` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagtrain.cli.train_mv")
