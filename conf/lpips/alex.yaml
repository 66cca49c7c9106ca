# Standard LPIPS v0.1 (AlexNet), as in the paper: torchvision's ImageNet AlexNet weights
# (alexnet-owt-7be5be79.pth) and the LPIPS v0.1 linear layers (alex.pth of the lpips package),
# as local files; nothing is downloaded. Without them, reports say "LPIPS not computed".
_target_: bagdata.metrics.lpips.LPIPSMetric
variant: alex
weights:
  trunk: ~/.cache/bag/lpips/alexnet-owt-7be5be79.pth
  linear: ~/.cache/bag/lpips/alex_v0.1.pth
device: cpu
batch_size: 8
