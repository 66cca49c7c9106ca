"""Moved to :mod:`bagdata.shards.spec` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagdata.shards.spec")
