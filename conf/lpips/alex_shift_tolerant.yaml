# Shift-tolerant LPIPS (ST-LPIPS, AlexNet; Ghildyal & Liu 2022). Its complete weights ship inside
# the PyPI package stlpips-pytorch (BSD-2): `pip install stlpips-pytorch --no-deps` (the package
# itself is never imported). Without the file, reports say "LPIPS not computed".
_target_: bagdata.metrics.lpips.LPIPSMetric
variant: alex_shift_tolerant
weights:
  file: pkg:stlpips-pytorch/stlpips_pytorch/weights/vST0.0/alex_shift_tolerant.pth
device: cpu
batch_size: 8
