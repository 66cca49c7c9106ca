"""``manifest.json``: what a build holds (counts per split), how it was made (resolved config,
package versions) and what went wrong (broken assets, failed samples with reasons).

The manifest is recomputed from the shards and the per-shard logs present in ``out_dir`` every
time a job finishes, so it is complete after a resume and after the last job of an array; only
shards that verify (:func:`bagdata.shards.record.verify_shard`) count, and ``complete`` is true only
when every planned shard does and the failed samples stay within ``max_failure_fraction``.
"""

from __future__ import annotations

import importlib.metadata
import json
import platform
from pathlib import Path

from bagdata import shards as S
from bagdata.shards import record as R
from bagdata.build.worker import ShardResult, log_path
from bagdata.io import write_atomic

_PACKAGES = ("bag-toolkit", "numpy", "torch", "pyrender", "PyOpenGL", "trimesh", "webdataset", "anny", "hydra-core",
             "pillow", "ray")


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages a build depends on (None if absent)."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def collect(out_dir: str | Path, planned: dict[str, list[str]], digest: str | None = None) -> dict:
    """Counts and failures of the shards that verify (:func:`bagdata.shards.record.verify_shard`), from
    their logs, and the reasons the others do not. planned: split -> shard names; digest: the build's
    content digest (None: shards are taken as they are, only their tars checked)."""
    out_dir = Path(out_dir)
    splits, failures, unverified = {}, [], []
    totals = dict.fromkeys(("body", "retarget", "render", "encode", "write"), 0.0)
    total_bytes = 0
    for split, names in planned.items():
        done = []
        samples = 0
        for n in names:
            log = log_path(out_dir, n)
            if digest is not None:
                reason = R.verify_shard(out_dir, n, digest)
            elif not (out_dir / n).exists() or not log.exists():
                reason = "missing"
            else:
                reason = None
            if reason is not None:
                if reason != "missing":
                    unverified.append({"shard": n, "reason": reason})
                continue
            done.append(n)
            r = ShardResult.from_dict(json.loads(log.read_text()))
            samples += r.num_samples
            total_bytes += r.bytes
            for k, v in r.seconds.items():
                totals[k] = totals.get(k, 0.0) + v
            failures += [{"shard": n, "key": f.key, "stage": f.stage, "reason": f.reason} for f in r.failures]
        splits[split] = {"shards_planned": len(names), "shards_done": len(done), "samples": samples,
                         "shards": done}
    return {"splits": splits, "failures": failures, "seconds": totals, "bytes": total_bytes, "unverified": unverified}


def job_failures(out_dir: str | Path, names: list[str]) -> tuple[int, list[tuple[str, int]]]:
    """Failed samples in the logs of shards ``names`` and their reasons, most common first."""
    failed, reasons = 0, {}
    for n in names:
        log = log_path(out_dir, n)
        if not log.is_file():
            continue
        for f in ShardResult.from_dict(json.loads(log.read_text())).failures:
            failed += 1
            why = f"{f.stage}: {f.reason}"
            why = why if len(why) <= 160 else why[:157] + "..."
            reasons[why] = reasons.get(why, 0) + 1
    return failed, sorted(reasons.items(), key=lambda kv: -kv[1])


def write_manifest(out_dir: str | Path, config: dict, planned: dict[str, list[str]], skipped_assets: list[dict],
                   num_assets: int, extra: dict, digest: str | None = None, sizes: dict[str, int] | None = None,
                   max_failure_fraction: float = 1.0) -> Path:
    """Write ``out_dir/manifest.json`` atomically; returns its path.

    ``complete`` is true only when every planned shard verifies (``digest``) and the failed samples
    are at most ``max_failure_fraction`` of the planned ones (``sizes``: samples planned per shard).
    """
    out_dir = Path(out_dir)
    info = collect(out_dir, planned, digest)
    samples = sum(s["samples"] for s in info["splits"].values())
    planned_samples = sum(sizes.values()) if sizes else samples + len(info["failures"])
    fraction = len(info["failures"]) / planned_samples if planned_samples else 0.0
    all_done = all(s["shards_done"] == s["shards_planned"] for s in info["splits"].values())
    manifest = {
        "format_version": S.FORMAT_VERSION,
        "complete": all_done and fraction <= max_failure_fraction and (samples > 0 or planned_samples == 0),
        "config_digest": digest,
        "num_samples": samples,
        "num_samples_planned": planned_samples,
        "failure_fraction": round(fraction, 6),
        "max_failure_fraction": max_failure_fraction,
        "bytes_per_sample": info["bytes"] / samples if samples else None,
        "splits": info["splits"],
        "unverified_shards": info["unverified"],
        "num_assets": num_assets,
        "skipped_assets": skipped_assets,
        "failures": info["failures"],
        "seconds_per_stage": info["seconds"],
        "packages": package_versions(),
        "config": config,
        **extra,
    }
    path = out_dir / "manifest.json"
    write_atomic(path, json.dumps(manifest, indent=1, default=str))
    return path
