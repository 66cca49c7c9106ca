"""Body models in the world frame of :mod:`bagdata.conventions` (anny default, SMPL-X optional)."""

from bagdata.body.base import BodyModel, BodyOutput, BodyParams, lbs

__all__ = ["BodyModel", "BodyOutput", "BodyParams", "lbs"]
