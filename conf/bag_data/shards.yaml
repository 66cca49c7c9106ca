# Training data: webdataset shards written by bag-build, read through bagdata.reader.
_target_: bagtrain.data.ShardData
train_shards: null  # e.g. out/build/train-{000000..000099}.tar
val_shards: null  # e.g. out/build/test-{000000..000009}.tar
resolution: 320  # pixels per view: a 640^2 frame
cond_resolution: 320
shuffle: 1000
resample: false
num_workers: 4
num_val_samples: 4
