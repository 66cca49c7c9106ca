"""The webdataset shards of ``bag-build``: the contract between the data jobs, the trainers and users.

- :mod:`~bagdata.shards.format`: the members of a sample, :class:`SampleMeta`, encoding, and
  :func:`write_shard` (atomic, byte-reproducible);
- :mod:`~bagdata.shards.reader`: the safe reader (only the format's members, PNG-only decoders, keys
  checked); :func:`read_shard`, :func:`count_samples`;
- :mod:`~bagdata.shards.loader`: the trainers' loader -> :class:`~bagdata.shards.loader.Batch` of tensors;
- :mod:`~bagdata.shards.spec`: shard specs (folders, globs, brace ranges, ``@weight`` mixes) -> URLs;
- :mod:`~bagdata.shards.record`: the build record (``build.json``, content digests) and shard verification.

The names of :mod:`~bagdata.shards.format` are importable from here (``from bagdata.shards import write_shard``).
"""

from bagdata.shards.format import (FORMAT_VERSION, READABLE_FORMAT_VERSIONS, SAMPLE_KEYS, SPLITS, TEST_EXTRA_KEYS,
                                   XYZ_ENCODINGS, KEY_RE, AssetRef, Sample, SampleMeta, check_format_version, check_xyz_header,
                                   decode_xyz, encode_png, encode_sample, encode_xyz, list_shards, quantize_xyz,
                                   remove_stale_temporaries, rig_metadata, shard_name, write_shard)
from bagdata.shards.reader import count_samples, read_shard
from bagdata.shards.spec import resolve_shard_urls

__all__ = ["FORMAT_VERSION", "READABLE_FORMAT_VERSIONS", "SAMPLE_KEYS", "SPLITS", "TEST_EXTRA_KEYS", "XYZ_ENCODINGS", "KEY_RE",
           "AssetRef", "Sample", "SampleMeta", "check_format_version", "check_xyz_header", "count_samples",
           "decode_xyz", "encode_png", "encode_sample", "encode_xyz", "list_shards", "quantize_xyz", "read_shard",
           "remove_stale_temporaries", "resolve_shard_urls", "rig_metadata", "shard_name", "write_shard"]
