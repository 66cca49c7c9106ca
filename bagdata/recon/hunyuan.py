"""Moved to :mod:`bagtrain.recon.hunyuan` (this alias goes in the next release)."""

from bagdata._moved import moved

moved(__name__, "bagtrain.recon.hunyuan")
