"""The ``bag-build`` job: plan the dataset, build this job's share of the shards, write the manifest
and the previews.

Rerunning the same command resumes, honestly: ``out_dir/build.json`` records the content config
(:mod:`.record`) and a shard is skipped only when it *verifies* (its log names this config's digest,
the tar opens whole and holds the logged sample count); a missing, truncated or foreign shard is
rebuilt. A rerun with a different content config (another seed, resolution, body, asset set, ...)
into the same ``out_dir`` is refused with an error naming the differing keys, unless
``overwrite=true`` (the other build's shards are deleted and rebuilt). A job in which more than
``max_failure_fraction`` of its samples fail (every one, say) ends with :class:`BuildFailed` after
writing the manifest, which then says ``complete: false``. A full disk ends the job with one
:class:`~bagdata.build.distribute.DiskFull` line naming the shard, ``out_dir`` and how many verified shards
are kept; the temporaries of the interrupted shards are deleted, and the same command resumes once there is space.
"""

from __future__ import annotations

import contextlib
import logging
import os
import tarfile
import time
from dataclasses import dataclass
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from bagdata import checks
from bagdata.body.sampling import sample_bodies
from bagdata.shards import record as R
from bagdata.build.distribute import DISTRIBUTORS, DiskFull, run_local, run_ray
from bagdata.build.manifest import job_failures, write_manifest
from bagdata.build.plan import ShardTask, catalog_for, job_share, make_plan, num_bodies_for, split_record
from bagdata.build.preview import write_previews
from bagdata.build.worker import ShardResult, log_path

logger = logging.getLogger(__name__)

#: Shards per split are numbered with six digits (:func:`bagdata.shards.shard_name`).
MAX_SHARDS_PER_SPLIT = 10**6


class BuildFailed(ValueError):
    """A job whose samples failed beyond ``max_failure_fraction`` (the message says how many and why)."""


@dataclass(frozen=True)
class BuildSummary:
    """What one run of the job did. failure_fraction: failed samples / planned samples of this job's shards."""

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
    failure_fraction: float = 0.0
    digest: str = ""


def default_workers() -> int:
    """The cores this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def check_config(cfg: DictConfig) -> None:
    """Range and type checks of the job's keys; each failure is a ``ValueError`` naming the override key."""
    n = checks.as_int(cfg.num_samples, "num_samples", lo=1)
    checks.as_int(cfg.samples_per_body, "samples_per_body", lo=1)
    per_shard = checks.as_int(cfg.samples_per_shard, "samples_per_shard", lo=1)
    if -(-n // per_shard) > MAX_SHARDS_PER_SPLIT:
        raise ValueError(f"num_samples={n} at samples_per_shard={per_shard} makes more than {MAX_SHARDS_PER_SPLIT} "
                         f"shards per split: raise samples_per_shard")
    checks.as_float(cfg.test_fraction, "test_fraction", lo=0.0, hi=1.0, hi_open=True)
    checks.as_int(cfg.seed, "seed", lo=0)
    checks.as_int(cfg.num_workers, "num_workers", lo=1, none_ok=True)
    checks.as_int(cfg.gl_threads, "gl_threads", lo=0, none_ok=True)
    checks.one_of(cfg.distributor, "distributor", DISTRIBUTORS)
    count = checks.as_int(cfg.job.count, "job.count", lo=1)
    checks.as_int(cfg.job.index, "job.index", lo=0, hi=count - 1)
    checks.as_resolution(cfg.render.resolution, "render.resolution")
    checks.as_resolution(cfg.render.get("cond_resolution"), "render.cond_resolution", none_ok=True)
    checks.as_int(cfg.preview.samples, "preview.samples", lo=0)
    checks.as_resolution(cfg.preview.resolution, "preview.resolution")
    checks.as_bool(cfg.check_quality, "check_quality")
    checks.as_float(cfg.max_inside_fraction, "max_inside_fraction", lo=0.0, hi=1.0)
    checks.as_float(cfg.get("max_failure_fraction", 1.0), "max_failure_fraction", lo=0.0, hi=1.0)
    checks.as_bool(cfg.get("overwrite", False), "overwrite")
    if "outfit" in cfg and cfg.outfit is not None:
        checks.as_int(cfg.outfit.get("max_assets", 1), "outfit.max_assets", lo=1)
        checks.as_float(cfg.outfit.get("single_probability", 0.5), "outfit.single_probability", lo=0.0, hi=1.0)


def plan_tasks(cfg: DictConfig) -> tuple[list[ShardTask], object]:
    """The full shard list of the config, and the asset library it was planned from."""
    if cfg.get("source") is not None:  # a task's own sample source (bag-build task=objects)
        return instantiate(cfg.source).plan(cfg)
    body = instantiate(cfg.body.model)
    n_bodies = num_bodies_for(int(cfg.num_samples), int(cfg.samples_per_body))
    bodies = sample_bodies(body, instantiate(cfg.body.shape_sampler), instantiate(cfg.body.pose_sampler),
                           n=n_bodies, seed=int(cfg.seed))
    library = instantiate(cfg.assets.library)
    catalog = catalog_for(library, body)  # every asset registered to the selected body model, else ValueError
    tasks = make_plan(bodies, catalog, int(cfg.num_samples), int(cfg.samples_per_body), int(cfg.samples_per_shard),
                      float(cfg.test_fraction), int(cfg.seed), instantiate(cfg.outfit), split=str(cfg.split))
    return tasks, library


def remove_stale(out_dir: Path, tasks: list[ShardTask]) -> int:
    """Delete temporaries a killed run left for this job's shards; returns how many."""
    n = 0
    for t in tasks:
        for p in list(out_dir.glob(f"{t.name}.tmp-*")) + list((out_dir / "logs").glob(f"{Path(t.name).stem}.json.tmp-*")):
            p.unlink(missing_ok=True)
            n += 1
    return n


def remove_shard(out_dir: Path, name: str) -> None:
    """Delete a shard and its log (the log last: a shard never exists without one)."""
    (out_dir / name).unlink(missing_ok=True)
    log_path(out_dir, name).unlink(missing_ok=True)


def claim_out_dir(out_dir: Path, content: dict, digest: str, overwrite: bool) -> None:
    """Make ``out_dir`` this build's: refuse one made by another content config (naming the differing
    keys) unless ``overwrite``, which deletes the other build's shards; then write ``build.json``."""
    old = R.read_record(out_dir)
    same = old is not None and old["digest"] == digest
    # same config: unverified shards of this build are rebuilt by the caller, not deleted (nor verified) here
    foreign = [] if same else [p.name for p in sorted(out_dir.glob("*.tar"))
                               if R.verify_shard(out_dir, p.name, digest) is not None]
    if old is not None and not same:
        what = R.describe_difference(old["content"], content)
        if not overwrite:
            raise ValueError(f"out_dir={out_dir} holds a build made with another config ({what}); pass "
                             f"overwrite=true to delete it and build this one there, or choose another out_dir")
        logger.warning("overwrite=true: deleting %d shards of the previous build in %s (%s)", len(foreign), out_dir,
                       what)
    elif old is None and foreign:
        if not overwrite:
            raise ValueError(f"out_dir={out_dir} holds {len(foreign)} shards with no build record (build.json), "
                             f"e.g. {foreign[0]}; pass overwrite=true to delete them and build there, or choose "
                             f"another out_dir")
        logger.warning("overwrite=true: deleting %d shards without a build record in %s", len(foreign), out_dir)
    for name in foreign:
        remove_shard(out_dir, name)
    R.write_record(out_dir, content, digest)


@contextlib.contextmanager
def _stop_on_full_disk(out_dir: Path, mine: list[ShardTask], digest: str):
    """Turn a :class:`DiskFull` of the shard writers into one line that says what is kept and what to do,
    after deleting the interrupted shards' temporaries (they only take space)."""
    try:
        yield
    except DiskFull as e:
        remove_stale(out_dir, mine)
        kept = sum(R.verify_shard(out_dir, t.name, digest) is None for t in mine)
        raise DiskFull(e.shard, f"no space left on the device writing {e.shard} into out_dir={out_dir} ({kept} of "
                                f"{len(mine)} shards written and verified, kept); free space there (or move out_dir "
                                f"to a larger disk) and rerun the same command: it resumes from the verified "
                                f"shards") from e


def run(cfg: DictConfig) -> BuildSummary:
    """Run the job described by the composed ``conf/build.yaml``."""
    t0 = time.perf_counter()
    check_config(cfg)
    if "assets" not in cfg or cfg.assets is None:
        raise ValueError("no asset library configured: pass assets=builtin|makehuman|folder")
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    tasks, library = plan_tasks(cfg)
    content = R.content_config(resolved, [[a.id, a.category, int(a.z_depth)] for a in library])
    digest = R.content_digest(content)
    worker = {**resolved["worker"], "digest": digest}  # each worker process builds it; the digest goes in every log
    claim_out_dir(out_dir, content, digest, bool(cfg.get("overwrite", False)))
    mine = job_share(tasks, int(cfg.job.index), int(cfg.job.count))
    if remove_stale(out_dir, mine):
        logger.info("removed temporaries of an interrupted run")
    pending = []
    for t in mine:
        reason = R.verify_shard(out_dir, t.name, digest)
        if reason is None:
            continue
        if reason != "missing":
            logger.warning("rebuilding %s: %s", t.name, reason)
            remove_shard(out_dir, t.name)
        pending.append(t)
    workers = int(cfg.num_workers) if cfg.num_workers is not None else default_workers()
    gl_threads = None if cfg.gl_threads is None else int(cfg.gl_threads)
    logger.info("%d shards planned, %d for job %d/%d, %d to build on %d %s workers", len(tasks), len(mine),
                cfg.job.index, cfg.job.count, len(pending), workers, cfg.distributor)
    total = sum(len(t.samples) for t in mine)
    done = total - sum(len(t.samples) for t in pending)
    built, skipped, samples, failures, errors = 0, len(mine) - len(pending), 0, 0, []
    with tqdm(total=total, initial=done, desc="bag-build", unit="sample", dynamic_ncols=True) as bar, \
            _stop_on_full_disk(out_dir, mine, digest):
        if cfg.distributor == "ray":
            stream = run_ray(worker, pending, workers, cfg.ray.address, cfg.ray.num_cpus, bar.update, library,
                             gl_threads)
        else:
            stream = run_local(worker, pending, workers, bar.update, library, gl_threads)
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
    sizes = {t.name: len(t.samples) for t in tasks}
    skipped_assets = [{"path": s.path, "reason": s.reason} for s in library.skipped]
    max_fail = float(cfg.get("max_failure_fraction", 1.0))
    manifest = write_manifest(out_dir, resolved, planned, skipped_assets, len(library),
                              {"job": {"index": int(cfg.job.index), "count": int(cfg.job.count)},
                               "split": split_record(tasks, str(cfg.split)),
                               "shard_errors": [{"shard": n, "reason": r} for n, r in errors]},
                              digest=digest, sizes=sizes, max_failure_fraction=max_fail)
    try:
        write_previews(out_dir, int(cfg.preview.samples), int(cfg.preview.resolution))
    except (ValueError, OSError, tarfile.TarError) as e:  # another job's shard may be half-verified: no previews
        logger.warning("preview sheets not written: %s", e)
    failed, reasons = job_failures(out_dir, [t.name for t in mine])
    fraction = failed / total if total else 0.0
    summary = BuildSummary(out_dir, len(tasks), len(mine), built, skipped, samples, failures, tuple(errors),
                           time.perf_counter() - t0, manifest, fraction, digest)
    logger.info("built %d shards (%d samples, %d failed), skipped %d verified, in %.1f s; manifest %s",
                built, samples, failures, skipped, summary.seconds, manifest)
    if total and (failed == total or fraction > max_fail):
        (first, times), kinds = reasons[0], len(reasons)
        raise BuildFailed(f"{failed} of {total} samples of this job failed ({fraction:.0%}, max_failure_fraction="
                          f"{max_fail:g}); most common ({times}x of {kinds} distinct): {first}; all reasons in "
                          f"{manifest}")
    return summary
