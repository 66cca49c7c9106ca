"""bagdata: bodies, assets, rendering and webdataset shards for body-aligned wearable generation."""

__version__ = "0.1.0"
