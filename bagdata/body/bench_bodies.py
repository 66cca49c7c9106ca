"""The bodies of the benchmarks (scripts/bench_penetration.py, scripts/bench_retarget.py): the same
bodies for the same ``bench.num_bodies`` and ``bench.seed`` (``conf/bench/penetration.yaml``) in both:
four extreme phenotypes first, then bodies drawn by the configured samplers."""

from __future__ import annotations

import torch
from hydra.utils import instantiate

#: (name, weight, muscle) of the extreme bodies that come first; the other phenotypes stay at 0.5
EXTREMES = (("thin", 0.0, 0.5), ("heavy", 1.0, 0.5), ("heavy-muscular", 1.0, 1.0), ("thin-frail", 0.0, 0.0))


def body_names(num_bodies: int) -> list[str]:
    """Names of the benchmark bodies: the extremes, then ``sampled-<k>``."""
    return [e[0] for e in EXTREMES][:num_bodies] + [f"sampled-{k}" for k in range(max(num_bodies - len(EXTREMES), 0))]


def body_index(spec, num_bodies: int) -> int:
    """A body chosen by index or by name (``heavy``, ``thin``, ``sampled-3``)."""
    names = body_names(num_bodies)
    if isinstance(spec, int) or str(spec).lstrip("-").isdigit():
        i = int(spec)
        if not 0 <= i < num_bodies:
            raise ValueError(f"bench.body={spec} is outside [0, {num_bodies})")
        return i
    if spec not in names:
        raise ValueError(f"bench.body={spec!r} is not one of {names}")
    return names.index(spec)


def bench_bodies(model, body_cfg, num_bodies: int, seed: int):
    """``model.forward`` of ``num_bodies`` bodies: the :data:`EXTREMES` first (default pose arm
    angle drawn from ``seed``), then bodies drawn by the configured samplers with ``seed``."""
    from bagdata.body.sampling import sample_bodies

    if num_bodies < 1:
        raise ValueError(f"bench.num_bodies must be >= 1, got {num_bodies}")
    n_ext = min(len(EXTREMES), num_bodies)
    lab = model.shape_labels
    shapes = model.default_shape().repeat(n_ext, 1).clone().to(torch.float64)
    for row, (_, weight, muscle) in enumerate(EXTREMES[:n_ext]):
        shapes[row, lab.index("weight")] = weight
        shapes[row, lab.index("muscle")] = muscle
    lam = torch.rand(n_ext, generator=torch.Generator().manual_seed(seed + 1), dtype=torch.float64)
    n_sampled = num_bodies - n_ext
    if n_sampled:
        params = sample_bodies(model, instantiate(body_cfg.shape_sampler), instantiate(body_cfg.pose_sampler),
                               n_sampled, seed=seed)
        shapes = torch.cat([shapes, torch.tensor([p.shape for p in params], dtype=torch.float64)
                            .reshape(-1, model.num_shape)])
        lam = torch.cat([lam, torch.tensor([p.arm_lambda for p in params], dtype=torch.float64)])
    with torch.no_grad():
        return model.forward(shapes.to(model.dtype), lam.to(model.dtype))
