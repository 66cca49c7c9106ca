"""Seeded sampling of body shapes and T-to-A arm poses.

Every sampler takes an explicit ``torch.Generator`` (or a seed through :func:`sample_bodies`); the
same seed gives the same bodies. Defaults are set in ``conf/body/*.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from bagdata.body.base import BodyModel, BodyParams


@dataclass(frozen=True)
class BetasNormal:
    """SMPL-X betas: N(0, std) on the first ``num_sampled`` coefficients, clipped to +-clip; the rest 0."""

    num_sampled: int
    std: float
    clip: float

    def __call__(self, model: BodyModel, n: int, generator: torch.Generator) -> torch.Tensor:
        out = torch.zeros(n, model.num_shape, dtype=torch.float64)
        k = min(self.num_sampled, model.num_shape)
        out[:, :k] = (torch.randn(n, k, generator=generator, dtype=torch.float64) * self.std).clamp(-self.clip,
                                                                                                      self.clip)
        return out


@dataclass(frozen=True)
class PhenotypeUniform:
    """anny phenotypes: each uniform on its own ``[low, high]`` range (keys = phenotype labels)."""

    ranges: dict

    def __call__(self, model: BodyModel, n: int, generator: torch.Generator) -> torch.Tensor:
        unknown = set(self.ranges) - set(model.shape_labels)
        if unknown:
            raise ValueError(f"unknown phenotypes {sorted(unknown)}; {model.name} has {model.shape_labels}")
        out = model.default_shape().repeat(n, 1)
        for i, label in enumerate(model.shape_labels):
            if label in self.ranges:
                low, high = self.ranges[label]
                out[:, i] = low + (high - low) * torch.rand(n, generator=generator, dtype=torch.float64)
        return out


@dataclass(frozen=True)
class AnnySimpleShape:
    """anny's own ``SimpleShapeDistribution`` (WHO-calibrated height/weight given age and gender),
    with the morphological age drawn uniformly in ``age_range`` years."""

    age_range: tuple[float, float]

    def __call__(self, model: BodyModel, n: int, generator: torch.Generator) -> torch.Tensor:
        from anny.shape_distribution import SimpleShapeDistribution

        inner = model.model  # the wrapped anny.Anny
        age = torch.distributions.Uniform(torch.tensor(float(self.age_range[0]), dtype=torch.float64),
                                          torch.tensor(float(self.age_range[1]), dtype=torch.float64))
        dist = SimpleShapeDistribution(inner, morphological_age_distribution=age)
        seed = int(torch.randint(0, 2**62, (1,), generator=generator))
        with torch.random.fork_rng(devices=[]):  # anny samples from the global RNG: isolate it
            torch.manual_seed(seed)
            _, pheno = dist.sample(n)
        return torch.stack([pheno[label].to(torch.float64) for label in model.shape_labels], dim=1).clamp(0.0, 1.0)


@dataclass(frozen=True)
class ArmLambdaUniform:
    """Arm pose lambda ~ U(low, high): 0 = T-pose, 1 = A-pose."""

    low: float = 0.0
    high: float = 1.0

    def __call__(self, n: int, generator: torch.Generator) -> torch.Tensor:
        if not 0.0 <= self.low <= self.high <= 1.0:
            raise ValueError(f"arm lambda range must satisfy 0 <= low <= high <= 1, got {self.low}, {self.high}")
        return self.low + (self.high - self.low) * torch.rand(n, generator=generator, dtype=torch.float64)


def sample_bodies(model: BodyModel, shape_sampler, pose_sampler: ArmLambdaUniform, n: int,
                  seed: int) -> list[BodyParams]:
    """Draw ``n`` bodies of ``model``; the same ``seed`` gives identical bodies."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    gen = torch.Generator().manual_seed(int(seed))
    shapes = shape_sampler(model, n, gen)
    lams = pose_sampler(n, gen)
    return [BodyParams(model=model.name, shape=tuple(float(x) for x in s), arm_lambda=float(l))
            for s, l in zip(shapes, lams)]
