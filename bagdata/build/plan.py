"""The dataset plan: which body and which asset(s) every sample gets, its split and its shard.

Everything here is a pure function of the seed, the sampled bodies and the asset catalogue, so
every job of an array (and every rerun) computes the same plan and the same shard list.

Splits (``split=``, :data:`SPLIT_MODES`), each a seeded choice of ``test_fraction`` of something (at
least one when there are two or more):

* ``by_body``: bodies are assigned to ``train`` or ``test``; all samples of a body share its split, so
  the test split holds bodies never seen in training (every asset may appear in both).
* ``by_asset``: assets are assigned to ``train`` or ``test``, and so are samples; a train sample wears
  train assets only and a test sample test assets only, so no test asset is ever seen in training
  (bodies may appear in both).
* ``both``: test bodies wear test assets only: unseen bodies and unseen assets at once.

:func:`split_record` says what a plan holds per split (asset ids, body counts, what is shared), for
the manifest.

Every asset must be registered to the selected body model (:func:`catalog_for`): a mismatch is an
error here, at planning time, not a failure of every sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bagdata.body.base import BodyParams
from bagdata.shards import shard_name

#: What the test split holds unseen (see the module docstring).
SPLIT_MODES = ("by_body", "by_asset", "both")

#: Categories that cover what ``top`` and ``bottom`` cover, so they are never worn with them.
_FULL_BODY = ("suit", "dress")


@dataclass(frozen=True)
class CatalogEntry:
    """What the planner needs to know of an asset: id, category, layer depth."""

    id: str
    category: str
    z_depth: int


@dataclass(frozen=True)
class SamplePlan:
    """One sample to produce. index: global sample index; key: its ``__key__``; seed: its RNG seed
    (colour jitter, augmentation); asset_ids: inner to outer layer."""

    index: int
    key: str
    split: str
    body_index: int
    body: BodyParams
    asset_ids: tuple[str, ...]
    seed: int


@dataclass(frozen=True)
class ShardTask:
    """One shard: its split, index and samples (written as one whole tar)."""

    split: str
    index: int
    samples: tuple[SamplePlan, ...]

    @property
    def name(self) -> str:
        return shard_name(self.split, self.index)


class OutfitSampler:
    """Draws the asset(s) of a sample: one asset uniformly at random, and with probability
    ``1 - single_probability`` up to ``max_assets - 1`` more of other categories (never a top or
    bottom with a suit or dress), ordered inner to outer by layer depth."""

    def __init__(self, max_assets: int = 3, single_probability: float = 0.5) -> None:
        if max_assets < 1:
            raise ValueError(f"max_assets must be >= 1, got {max_assets}")
        if not 0.0 <= single_probability <= 1.0:
            raise ValueError(f"single_probability must be in [0, 1], got {single_probability}")
        self.max_assets = int(max_assets)
        self.single_probability = float(single_probability)

    def __call__(self, catalog: list[CatalogEntry], rng: np.random.Generator) -> tuple[str, ...]:
        if not catalog:
            raise ValueError("the asset catalogue is empty: nothing to dress the bodies in")
        first = catalog[int(rng.integers(len(catalog)))]
        chosen = [first]
        if self.max_assets > 1 and rng.random() >= self.single_probability:
            extra = int(rng.integers(1, self.max_assets))
            for i in rng.permutation(len(catalog)):
                if len(chosen) > extra:
                    break
                cand = catalog[int(i)]
                if all(_compatible(cand.category, c.category) for c in chosen):
                    chosen.append(cand)
        chosen.sort(key=lambda e: (e.z_depth, e.id))
        return tuple(e.id for e in chosen)


def _compatible(a: str, b: str) -> bool:
    """Whether assets of categories ``a`` and ``b`` can be worn together."""
    if a == b:
        return False
    covers = {"top", "bottom", *_FULL_BODY}
    return not ((a in _FULL_BODY and b in covers) or (b in _FULL_BODY and a in covers))


def split_bodies(num_bodies: int, test_fraction: float, seed: int) -> np.ndarray:
    """(num_bodies,) bool, True for test bodies: a seeded choice of ``round(test_fraction * n)`` of them."""
    if not 0.0 <= test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in [0, 1), got {test_fraction}")
    n_test = int(round(test_fraction * num_bodies))
    if test_fraction > 0 and num_bodies >= 2:
        n_test = max(1, n_test)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E1]))
    is_test = np.zeros(num_bodies, dtype=bool)
    is_test[rng.permutation(num_bodies)[:n_test]] = True
    return is_test


def split_assets(asset_ids: list[str], test_fraction: float, seed: int) -> frozenset[str]:
    """The test assets: a seeded choice of ``round(test_fraction * n)`` of ``asset_ids`` (at least one, and
    at least one left for training). Raises ``ValueError`` with fewer than two assets."""
    if len(asset_ids) < 2:
        raise ValueError(f"split by asset needs at least 2 assets (one for each split), the library has "
                         f"{len(asset_ids)}: {list(asset_ids)}")
    n_test = min(len(asset_ids) - 1, max(1, int(round(test_fraction * len(asset_ids)))))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xA55E7]))
    order = sorted(asset_ids)
    return frozenset(order[int(i)] for i in rng.permutation(len(order))[:n_test])


def catalog_for(library, body_model) -> list["CatalogEntry"]:
    """The planner's catalogue of ``library`` (its stable order), checked against the selected body model.

    Every asset must be registered to ``body_model`` (:attr:`bagdata.assets.types.Asset.source_model`:
    ``.mhclo`` and built-in assets to anny's hm08 mesh, generic ones to their sidecar's body). Raises
    ``ValueError`` naming each mismatched asset (id and file), the model it is registered to and the
    selected one, instead of letting every sample fail.
    """
    if len(library) == 0:
        why = "; ".join(f"{k.path}: {k.reason}" for k in list(library.skipped)[:3]) or "no asset source configured"
        raise ValueError(f"the asset library is empty, nothing to dress the bodies in ({why})")
    wrong = [a for a in library if a.source_model != body_model.name]
    if wrong:
        listed = "; ".join(f"{a.id} ({a.source}) is registered to body model {a.source_model!r}" for a in wrong[:5])
        more = f" and {len(wrong) - 5} more" if len(wrong) > 5 else ""
        raise ValueError(f"{len(wrong)} of {len(library)} assets do not fit the selected body model "
                         f"{body_model.name!r}: {listed}{more}. Use assets registered to {body_model.name!r} "
                         f"(a generic asset's sidecar names its body model) or select the body they were made on")
    return [CatalogEntry(a.id, a.category, int(a.z_depth)) for a in library]


def sample_seed(seed: int, index: int) -> int:
    """The RNG seed of sample ``index`` of a dataset with ``seed`` (independent per sample)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint64)[0] >> 1)


def num_bodies_for(num_samples: int, samples_per_body: int) -> int:
    if num_samples < 1 or samples_per_body < 1:
        raise ValueError(f"num_samples and samples_per_body must be >= 1, got {num_samples}, {samples_per_body}")
    return math.ceil(num_samples / samples_per_body)


def make_plan(bodies: list[BodyParams], catalog: list[CatalogEntry], num_samples: int, samples_per_body: int,
              samples_per_shard: int, test_fraction: float, seed: int, outfit: OutfitSampler,
              split: str = "by_body") -> list[ShardTask]:
    """Every shard of the dataset, train shards first, each in sample-index order.

    bodies: ``num_bodies_for(num_samples, samples_per_body)`` sampled bodies; catalog: the library's
    assets in its stable order (:func:`catalog_for`). Sample ``i`` wears body ``i // samples_per_body``.
    split: one of :data:`SPLIT_MODES` (see the module docstring).
    """
    if split not in SPLIT_MODES:
        raise ValueError(f"split must be one of {SPLIT_MODES}, got {split!r}")
    if len(bodies) != num_bodies_for(num_samples, samples_per_body):
        raise ValueError(f"need {num_bodies_for(num_samples, samples_per_body)} bodies for {num_samples} samples "
                         f"at {samples_per_body} per body, got {len(bodies)}")
    if samples_per_shard < 1:
        raise ValueError(f"samples_per_shard must be >= 1, got {samples_per_shard}")
    if split != "by_body" and not test_fraction > 0:
        raise ValueError(f"split={split} holds assets out for the test split: it needs test_fraction > 0, "
                         f"got {test_fraction}")
    if split == "by_asset":  # samples, not bodies, are split
        test_sample = split_bodies(num_samples, test_fraction, seed)
    else:
        test_sample = np.repeat(split_bodies(len(bodies), test_fraction, seed), samples_per_body)[:num_samples]
    catalogs = {"train": catalog, "test": catalog}
    if split in ("by_asset", "both"):
        test_ids = split_assets([e.id for e in catalog], test_fraction, seed)
        catalogs = {"train": [e for e in catalog if e.id not in test_ids],
                    "test": [e for e in catalog if e.id in test_ids]}
    by_split: dict[str, list[SamplePlan]] = {"train": [], "test": []}
    for i in range(num_samples):
        b = i // samples_per_body
        s = sample_seed(seed, i)
        which = "test" if test_sample[i] else "train"
        assets = outfit(catalogs[which], np.random.default_rng(np.random.SeedSequence([s, 1])))
        by_split[which].append(SamplePlan(index=i, key=f"s{int(seed)}_{i:08d}", split=which, body_index=b,
                                          body=bodies[b], asset_ids=assets, seed=s))
    tasks = []
    for split in ("train", "test"):
        plans = by_split[split]
        for k in range(0, len(plans), samples_per_shard):
            tasks.append(ShardTask(split=split, index=k // samples_per_shard,
                                   samples=tuple(plans[k:k + samples_per_shard])))
    return tasks


def split_record(tasks: list[ShardTask], split: str) -> dict:
    """What the plan holds per split, for the manifest: the mode, each split's asset ids and body and sample
    counts, and the asset ids and body indices found in both splits (empty for what the mode holds out)."""
    seen = {w: {"assets": set(), "bodies": set(), "samples": 0} for w in ("train", "test")}
    for t in tasks:
        for p in t.samples:
            seen[p.split]["assets"].update(p.asset_ids)
            seen[p.split]["bodies"].add(p.body_index)
            seen[p.split]["samples"] += 1
    return {"mode": split,
            **{w: {"assets": sorted(v["assets"]), "bodies": len(v["bodies"]), "samples": v["samples"]}
               for w, v in seen.items()},
            "shared_assets": sorted(seen["train"]["assets"] & seen["test"]["assets"]),
            "shared_bodies": sorted(int(b) for b in seen["train"]["bodies"] & seen["test"]["bodies"])}


def job_share(tasks: list[ShardTask], index: int, count: int) -> list[ShardTask]:
    """The shards job ``index`` of ``count`` builds: every ``count``-th task from ``index``."""
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"job.index must be in [0, job.count) and job.count >= 1, got index={index}, count={count}")
    return tasks[index::count]
