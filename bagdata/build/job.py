"""The ``bag-build`` job: plan the dataset, build this job's share of the shards, write the manifest
and the previews. Rerunning the same command resumes: shards that exist are skipped."""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from bagdata.body.sampling import sample_bodies
from bagdata.build.distribute import DISTRIBUTORS, run_local, run_ray
from bagdata.build.manifest import write_manifest
from bagdata.build.plan import CatalogEntry, ShardTask, job_share, make_plan, num_bodies_for
from bagdata.build.preview import write_previews
from bagdata.build.worker import ShardResult

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class BuildSummary:
    """What one run of the job did."""

    out_dir: Path
    shards_planned: int
    shards_this_job: int
    shards_built: int
    shards_skipped: int
    samples_built: int
    failures: int
    shard_errors: tuple[tuple[str, str], ...]
    seconds: float
    manifest: Path


def default_workers() -> int:
    """The cores this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def plan_tasks(cfg: DictConfig) -> tuple[list[ShardTask], object]:
    """The full shard list of the config, and the asset library it was planned from."""
    if cfg.get("source") is not None:  # a task's own sample source (bag-build task=objects)
        return instantiate(cfg.source).plan(cfg)
    body = instantiate(cfg.body.model)
    n_bodies = num_bodies_for(int(cfg.num_samples), int(cfg.samples_per_body))
    bodies = sample_bodies(body, instantiate(cfg.body.shape_sampler), instantiate(cfg.body.pose_sampler),
                           n=n_bodies, seed=int(cfg.seed))
    library = instantiate(cfg.assets.library)
    catalog = [CatalogEntry(a.id, a.category, int(a.z_depth)) for a in library]
    tasks = make_plan(bodies, catalog, int(cfg.num_samples), int(cfg.samples_per_body), int(cfg.samples_per_shard),
                      float(cfg.test_fraction), int(cfg.seed), instantiate(cfg.outfit))
    return tasks, library


def remove_stale(out_dir: Path, tasks: list[ShardTask]) -> int:
    """Delete temporaries a killed run left for this job's shards; returns how many."""
    n = 0
    for t in tasks:
        for p in list(out_dir.glob(f"{t.name}.tmp-*")) + list((out_dir / "logs").glob(f"{Path(t.name).stem}.json.tmp-*")):
            p.unlink(missing_ok=True)
            n += 1
    return n


def run(cfg: DictConfig) -> BuildSummary:
    """Run the job described by the composed ``conf/build.yaml``."""
    t0 = time.perf_counter()
    if cfg.distributor not in DISTRIBUTORS:
        raise ValueError(f"distributor must be one of {DISTRIBUTORS}, got {cfg.distributor!r}")
    if "assets" not in cfg or cfg.assets is None:
        raise ValueError("no asset library configured: pass assets=builtin|makehuman|folder")
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    tasks, library = plan_tasks(cfg)
    mine = job_share(tasks, int(cfg.job.index), int(cfg.job.count))
    if remove_stale(out_dir, mine):
        logger.info("removed temporaries of an interrupted run")
    pending = [t for t in mine if not (out_dir / t.name).exists()]
    workers = int(cfg.num_workers) if cfg.num_workers is not None else default_workers()
    logger.info("%d shards planned, %d for job %d/%d, %d to build on %d %s workers", len(tasks), len(mine),
                cfg.job.index, cfg.job.count, len(pending), workers, cfg.distributor)
    total = sum(len(t.samples) for t in mine)
    done = total - sum(len(t.samples) for t in pending)
    built, skipped, samples, failures, errors = 0, len(mine) - len(pending), 0, 0, []
    with tqdm(total=total, initial=done, desc="bag-build", unit="sample", dynamic_ncols=True) as bar:
        if cfg.distributor == "ray":
            stream = run_ray(resolved, pending, workers, cfg.ray.address, cfg.ray.num_cpus, bar.update, library)
        else:
            stream = run_local(resolved, pending, workers, bar.update, library)
        for result in stream:
            if isinstance(result, ShardResult):
                built += not result.skipped
                skipped += result.skipped
                samples += result.num_samples
                failures += len(result.failures)
                bar.set_postfix(shards=f"{built + skipped}/{len(mine)}", failed=failures)
            else:
                errors.append(result)
                logger.error("shard %s not written: %s", *result)
    planned = {s: [t.name for t in tasks if t.split == s] for s in ("train", "test")}
    skipped_assets = [{"path": s.path, "reason": s.reason} for s in library.skipped]
    manifest = write_manifest(out_dir, resolved, planned, skipped_assets, len(library),
                              {"job": {"index": int(cfg.job.index), "count": int(cfg.job.count)},
                               "shard_errors": [{"shard": n, "reason": r} for n, r in errors]})
    write_previews(out_dir, int(cfg.preview.samples), int(cfg.preview.resolution))
    summary = BuildSummary(out_dir, len(tasks), len(mine), built, skipped, samples, failures, tuple(errors),
                           time.perf_counter() - t0, manifest)
    logger.info("built %d shards (%d samples, %d failed), skipped %d existing, in %.1f s; manifest %s",
                built, samples, failures, skipped, summary.seconds, manifest)
    return summary
