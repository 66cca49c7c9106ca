"""Object shards for the first training stage: any mesh collection rendered with the rig
(``bag-build task=objects``)."""
