"""LPIPS (Zhang et al. 2018) on the project's own AlexNet code, from local weight files.

Two variants, both AlexNet trunks with the LPIPS v0.1 head (per-layer unit-normalised features,
squared difference, learned 1x1 weights, spatial mean, sum over the five layers):

* ``alex`` - the standard LPIPS: torchvision's ImageNet AlexNet ``features`` (file keys
  ``features.{i}.weight|bias``, e.g. ``alexnet-owt-7be5be79.pth``) plus the LPIPS v0.1 linear
  layers (``alex.pth`` of the ``lpips`` package, keys ``lin{k}.model.1.weight``).
* ``alex_shift_tolerant`` - ST-LPIPS (Ghildyal & Liu, ECCV 2022): AlexNet with a stride-1 first
  convolution and reflect-padded [1, 2, 1] blur pooling, one complete file (trunk, blur filters,
  scaling layer, linear layers; keys ``net.slice{s}.{i}.*``) as shipped inside the PyPI package
  ``stlpips-pytorch`` (BSD-2) at ``stlpips_pytorch/weights/vST0.0/alex_shift_tolerant.pth``.

No torchvision, no download: files are read with ``torch.load(weights_only=True)``. A weight
location is a path (``~`` expanded) or ``pkg:<distribution>/<file in the distribution>``, found
through ``importlib.metadata`` without importing the package. With a file missing,
:class:`LPIPSMetric` reports that LPIPS was not computed instead of substituting a network.

Inputs are RGB on [0, 1] (composited); they are mapped to [-1, 1] as LPIPS expects.
"""

from __future__ import annotations

import importlib.metadata
import logging
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

logger = logging.getLogger(__name__)

VARIANTS = ("alex", "alex_shift_tolerant")
#: Channels of the five tapped AlexNet layers.
ALEX_CHANNELS = (64, 192, 384, 256, 256)
#: LPIPS v0.1 input scaling (applied to inputs on [-1, 1]).
SCALING_SHIFT = (-0.030, -0.088, -0.188)
SCALING_SCALE = (0.458, 0.448, 0.450)


class BlurPool(nn.Module):
    """Reflect-pad by ``2`` and blur with a normalised [1, 2, 1]^2 filter at stride 2, per channel.

    x: (B, C, H, W) -> (B, C, ceil(H/2) + 1, ceil(W/2) + 1) (ST-LPIPS's ``Downsample(pad_more)``).
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        a = torch.tensor([1.0, 2.0, 1.0])
        filt = a[:, None] * a[None, :]
        self.register_buffer("filt", (filt / filt.sum())[None, None].repeat(channels, 1, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv2d(F.pad(x, (2, 2, 2, 2), mode="reflect"), self.filt, stride=2, groups=x.shape[1])


class AlexNetTrunk(nn.Module):
    """AlexNet ``features`` with the five LPIPS taps (after each ReLU).

    shift_tolerant: False builds torchvision's layer list (so its state-dict keys load as they
    are); True builds ST-LPIPS's (stride-1 first conv, blur pooling), same layer indices as there.
    forward(x: (B, 3, H, W)) -> list of five feature maps (B, C_k, H_k, W_k).
    """

    def __init__(self, shift_tolerant: bool = False) -> None:
        super().__init__()
        relu = lambda: nn.ReLU(inplace=False)  # noqa: E731
        if not shift_tolerant:
            layers = [nn.Conv2d(3, 64, 11, stride=4, padding=2), relu(), nn.MaxPool2d(3, 2),
                      nn.Conv2d(64, 192, 5, padding=2), relu(), nn.MaxPool2d(3, 2),
                      nn.Conv2d(192, 384, 3, padding=1), relu(),
                      nn.Conv2d(384, 256, 3, padding=1), relu(),
                      nn.Conv2d(256, 256, 3, padding=1), relu()]
            self.taps = (1, 4, 7, 9, 11)
        else:
            layers = [nn.Conv2d(3, 64, 11, stride=1, padding=2), BlurPool(64), relu(),
                      nn.MaxPool2d(3, 1), BlurPool(64), nn.Conv2d(64, 192, 5, padding=2), relu(),
                      nn.MaxPool2d(3, 1), BlurPool(192), nn.Conv2d(192, 384, 3, padding=1), relu(),
                      nn.Conv2d(384, 256, 3, padding=1), relu(),
                      nn.Conv2d(256, 256, 3, padding=1), relu()]
            self.taps = (2, 6, 10, 12, 14)
        self.shift_tolerant = shift_tolerant
        self.features = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        outs = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in self.taps:
                outs.append(x)
        return outs


class LPIPSNet(nn.Module):
    """LPIPS v0.1 distance on an AlexNet trunk.

    forward(x0, x1: (B, 3, H, W) float on [-1, 1]) -> (B,) distances (0 for identical inputs).
    """

    def __init__(self, shift_tolerant: bool = False) -> None:
        super().__init__()
        self.trunk = AlexNetTrunk(shift_tolerant)
        self.register_buffer("shift", torch.tensor(SCALING_SHIFT).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor(SCALING_SCALE).view(1, 3, 1, 1))
        self.lins = nn.ModuleList(nn.Conv2d(c, 1, 1, bias=False) for c in ALEX_CHANNELS)

    def forward(self, x0: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
        if x0.shape != x1.shape or x0.ndim != 4 or x0.shape[1] != 3:
            raise ValueError(f"expected two (B, 3, H, W) batches, got {tuple(x0.shape)} and {tuple(x1.shape)}")
        f0 = self.trunk((x0 - self.shift) / self.scale)
        f1 = self.trunk((x1 - self.shift) / self.scale)
        total = 0.0
        for a, b, lin in zip(f0, f1, self.lins):
            d = (_unit(a) - _unit(b)) ** 2
            total = total + lin(d).mean(dim=(2, 3))
        return total[:, 0]


def _unit(x: torch.Tensor, eps: float = 1e-10) -> torch.Tensor:
    return x / (torch.sqrt((x * x).sum(dim=1, keepdim=True)) + eps)


# ------------------------------------------------------------------------------------------
# Weight files
# ------------------------------------------------------------------------------------------
def resolve_weight_file(spec: str) -> Path | None:
    """A weight location -> an existing file, or None if there is none.

    spec: a filesystem path (``~`` expanded) or ``pkg:<distribution>/<path inside it>``, e.g.
    ``pkg:stlpips-pytorch/stlpips_pytorch/weights/vST0.0/alex_shift_tolerant.pth``; the
    distribution is looked up with ``importlib.metadata`` (never imported).
    """
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"a weight location must be a non-empty string, got {spec!r}")
    if spec.startswith("pkg:"):
        dist_name, _, rel = spec[4:].partition("/")
        if not dist_name or not rel:
            raise ValueError(f"expected pkg:<distribution>/<file>, got {spec!r}")
        try:
            dist = importlib.metadata.distribution(dist_name)
        except importlib.metadata.PackageNotFoundError:
            return None
        path = Path(dist.locate_file(rel))
    else:
        path = Path(spec).expanduser()
    return path if path.is_file() else None


def _load(path: Path) -> dict[str, torch.Tensor]:
    sd = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(sd, dict):
        raise ValueError(f"{path} does not hold a state dict (got {type(sd).__name__})")
    return sd


def _fill(model: nn.Module, state: dict[str, torch.Tensor], source: str) -> nn.Module:
    """Load ``state`` into ``model`` requiring every parameter and buffer to be given."""
    missing = sorted(set(model.state_dict()) - set(state))
    if missing:
        raise ValueError(f"{source} lacks {len(missing)} LPIPS tensors, e.g. {missing[:4]}")
    model.load_state_dict(state, strict=True)
    return model.eval().requires_grad_(False)


def load_alex(trunk_file: str | Path, linear_file: str | Path) -> LPIPSNet:
    """Standard LPIPS: torchvision AlexNet ``features.*`` + LPIPS v0.1 ``lin{k}.model.1.weight``."""
    model = LPIPSNet(shift_tolerant=False)
    state = {k: v for k, v in model.state_dict().items() if k in ("shift", "scale")}
    for k, v in _load(Path(trunk_file)).items():
        if k.startswith("features."):
            state["trunk." + k] = v
    for k, v in _load(Path(linear_file)).items():
        if k.startswith("lin") and k.endswith(".model.1.weight"):
            state[f"lins.{int(k[3:k.index('.')])}.weight"] = v
    return _fill(model, state, f"{trunk_file} + {linear_file}")


def load_alex_shift_tolerant(file: str | Path) -> LPIPSNet:
    """ST-LPIPS AlexNet from its one file (keys ``net.slice{s}.{i}.*``, ``lin{k}.*``, ``scaling_layer.*``)."""
    model = LPIPSNet(shift_tolerant=True)
    state: dict[str, torch.Tensor] = {}
    for k, v in _load(Path(file)).items():
        parts = k.split(".")
        if parts[0] == "net" and parts[1].startswith("slice"):
            state["trunk.features." + ".".join(parts[2:])] = v
        elif parts[0].startswith("lin") and k.endswith(".model.1.weight"):
            state[f"lins.{int(parts[0][3:])}.weight"] = v
        elif parts[0] == "scaling_layer":
            state[parts[1]] = v
    return _fill(model, state, str(file))


class LPIPSMetric:
    """LPIPS of predicted views against ground-truth views, or an honest "not computed".

    variant: one of :data:`VARIANTS`.
    weights: weight locations (see :func:`resolve_weight_file`): ``{"trunk": ..., "linear": ...}``
        for ``alex``, ``{"file": ...}`` for ``alex_shift_tolerant``.
    device: torch device for the network.
    batch_size: views per forward pass.
    """

    def __init__(self, variant: str, weights, device: str = "cpu", batch_size: int = 8) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"LPIPS variant must be one of {VARIANTS}, got {variant!r}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        needed = ("trunk", "linear") if variant == "alex" else ("file",)
        weights = dict(weights or {})
        absent = [k for k in needed if k not in weights]
        if absent:
            raise ValueError(f"LPIPS variant {variant!r} needs weight entries {needed}, missing {absent}")
        self.variant = variant
        self.device = torch.device(device)
        self.batch_size = int(batch_size)
        files = {k: resolve_weight_file(str(weights[k])) for k in needed}
        lacking = [str(weights[k]) for k in needed if files[k] is None]
        if lacking:
            self.net = None
            self.status = f"LPIPS not computed: no weights for variant {variant} at {', '.join(lacking)}."
            logger.warning(self.status)
            return
        if variant == "alex":
            net = load_alex(files["trunk"], files["linear"])
        else:
            net = load_alex_shift_tolerant(files["file"])
        self.net = net.to(self.device)
        self.status = f"LPIPS variant {variant} (AlexNet, LPIPS v0.1 head) from {', '.join(map(str, files.values()))}."

    @property
    def available(self) -> bool:
        return self.net is not None

    @torch.no_grad()
    def __call__(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """pred, target: (N, H, W, 3) RGB on [0, 1] -> (N,) float64 LPIPS distances."""
        if self.net is None:
            raise RuntimeError(self.status)
        if pred.shape != target.shape or pred.ndim != 4 or pred.shape[-1] != 3:
            raise ValueError(f"expected two (N, H, W, 3) batches, got {tuple(pred.shape)} and {tuple(target.shape)}")
        out = []
        for i in range(0, pred.shape[0], self.batch_size):
            a = pred[i:i + self.batch_size].permute(0, 3, 1, 2).to(self.device, torch.float32) * 2 - 1
            b = target[i:i + self.batch_size].permute(0, 3, 1, 2).to(self.device, torch.float32) * 2 - 1
            out.append(self.net(a, b).double().cpu())
        return torch.cat(out)
