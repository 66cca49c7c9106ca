"""Moved to :mod:`bagdata.shards.reader` and :mod:`bagdata.shards.loader` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagdata.shards.reader", package=True)
moved(__name__, "bagdata.shards.loader", package=True)
