# @package _global_
# bag-build task=wearables (the default): bodies sampled, assets retargeted onto them, paired RGB / XYZ tiles.
source: null  # null: the wearable pipeline of bagdata.build (body, assets, outfit keys)
