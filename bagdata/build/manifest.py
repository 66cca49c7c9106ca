"""``manifest.json``: what a build holds (counts per split), how it was made (resolved config,
package versions) and what went wrong (broken assets, failed samples with reasons).

The manifest is recomputed from the shards and the per-shard logs present in ``out_dir`` every
time a job finishes, so it is complete after a resume and after the last job of an array.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
from pathlib import Path

from bagdata import shards as S
from bagdata.build.worker import ShardResult, log_path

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


def collect(out_dir: str | Path, planned: dict[str, list[str]]) -> dict:
    """Counts and failures of the shards present, from their logs. planned: split -> shard names."""
    out_dir = Path(out_dir)
    splits, failures = {}, []
    totals = dict.fromkeys(("body", "retarget", "render", "encode", "write"), 0.0)
    total_bytes = 0
    for split, names in planned.items():
        done = [n for n in names if (out_dir / n).exists()]
        samples = 0
        for n in done:
            log = log_path(out_dir, n)
            if not log.exists():
                continue
            r = ShardResult.from_dict(json.loads(log.read_text()))
            samples += r.num_samples
            total_bytes += r.bytes
            for k, v in r.seconds.items():
                totals[k] = totals.get(k, 0.0) + v
            failures += [{"shard": n, "key": f.key, "stage": f.stage, "reason": f.reason} for f in r.failures]
        splits[split] = {"shards_planned": len(names), "shards_done": len(done), "samples": samples,
                         "shards": done}
    return {"splits": splits, "failures": failures, "seconds": totals, "bytes": total_bytes}


def write_manifest(out_dir: str | Path, config: dict, planned: dict[str, list[str]], skipped_assets: list[dict],
                   num_assets: int, extra: dict) -> Path:
    """Write ``out_dir/manifest.json`` atomically; returns its path."""
    out_dir = Path(out_dir)
    info = collect(out_dir, planned)
    samples = sum(s["samples"] for s in info["splits"].values())
    manifest = {
        "format_version": S.FORMAT_VERSION,
        "complete": all(s["shards_done"] == s["shards_planned"] for s in info["splits"].values()),
        "num_samples": samples,
        "bytes_per_sample": info["bytes"] / samples if samples else None,
        "splits": info["splits"],
        "num_assets": num_assets,
        "skipped_assets": skipped_assets,
        "failures": info["failures"],
        "seconds_per_stage": info["seconds"],
        "packages": package_versions(),
        "config": config,
        **extra,
    }
    path = out_dir / "manifest.json"
    tmp = path.with_name(f"manifest.json.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(manifest, indent=1, default=str))
    os.replace(tmp, path)
    return path
