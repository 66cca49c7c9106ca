"""What made a build, and whether its shards are what they claim: the honest half of resuming.

``out_dir/build.json`` holds the *content config* of the build - the resolved job config less the
keys that only say where and how the job runs (:data:`RUN_KEYS`), plus the asset catalogue it was
planned from - and its digest. Every shard's log (``logs/<shard>.json``, written atomically before
the shard is renamed into place) records that digest and the shard's sample count. A shard
*verifies* when its log names the build's digest and the tar opens, ends with tar's end-of-archive
block and holds exactly the logged number of samples (:func:`verify_shard`). Nothing here depends on
what a sample is: any task that writes shards through :func:`bagdata.shards.write_shard` and logs
through :class:`bagdata.build.worker.ShardResult` is covered.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from bagdata.io import write_atomic
from bagdata.shards.reader import count_samples

#: Keys of the ``bag-build`` config (dotted below the top level) that do not shape the shards' bytes
#: (where and how the job runs, what it reports). Every other key - including any a new task adds -
#: is part of the digest.
RUN_KEYS = ("out_dir", "num_workers", "gl_threads", "distributor", "job", "preview", "ray", "hydra", "verbose",
            "overwrite", "max_failure_fraction", "worker.out_dir")
#: The build record in ``out_dir``.
RECORD_NAME = "build.json"


def content_config(resolved: dict, catalog: list | None = None) -> dict:
    """The part of a resolved job config that shapes the shards (``catalog``: the planned assets, e.g.
    ``[[id, category, z_depth], ...]``, stored under ``"catalog"``)."""
    content = _without(resolved, RUN_KEYS)
    if catalog is not None:
        content["catalog"] = [list(c) for c in catalog]
    return json.loads(json.dumps(content, sort_keys=True, default=str))


def _without(tree: dict, dotted: tuple[str, ...]) -> dict:
    """``tree`` less the ``dotted`` keys (``a`` or ``a.b``; absent ones ignored); ``tree`` is not changed."""
    out = dict(tree)
    for key in dotted:
        head, _, rest = key.partition(".")
        if not rest:
            out.pop(head, None)
        elif isinstance(out.get(head), dict):
            out[head] = _without(out[head], (rest,))
    return out


def content_digest(content: dict) -> str:
    """A short SHA-256 of the content config (stable across runs, processes and key order)."""
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()[:20]


def differing_keys(old, new, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested configs (added and removed keys included)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new), key=str):
            path = f"{prefix}.{k}" if prefix else str(k)
            if k not in old or k not in new:
                out.append(path)
            else:
                out += differing_keys(old[k], new[k], path)
        return out
    return [] if old == new else [prefix or "(root)"]


def _show(value) -> str:
    s = json.dumps(value, default=str)
    return s if len(s) <= 40 else s[:37] + "..."


def describe_difference(old: dict, new: dict, limit: int = 6) -> str:
    """``key: old -> new`` for the first ``limit`` differing keys (the catalogue summarised)."""
    parts = []
    keys = differing_keys(old, new)
    for k in keys[:limit]:
        if k.split(".")[0] == "catalog":
            parts.append(f"catalog: {len(old.get('catalog', []))} -> {len(new.get('catalog', []))} assets "
                         f"or their categories/layers")
            continue
        get = lambda d: _get(d, k)  # noqa: E731
        parts.append(f"{k}: {_show(get(old))} -> {_show(get(new))}")
    more = f" (and {len(keys) - limit} more)" if len(keys) > limit else ""
    return "; ".join(dict.fromkeys(parts)) + more


def _get(d, dotted: str):
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return "(unset)"
        d = d[part]
    return d


def read_record(out_dir: str | Path) -> dict | None:
    """``out_dir/build.json`` (``{"digest", "content"}``), or None if there is none."""
    path = Path(out_dir) / RECORD_NAME
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        if not isinstance(record, dict) or "digest" not in record or "content" not in record:
            raise ValueError("not a build record")
    except ValueError as e:
        raise ValueError(f"{path} is not a readable build record ({e}); delete it or pass overwrite=true") from None
    return record


def write_record(out_dir: str | Path, content: dict, digest: str) -> Path:
    """Write ``out_dir/build.json`` atomically (concurrent array jobs write the same bytes)."""
    path = Path(out_dir) / RECORD_NAME
    write_atomic(path, json.dumps({"digest": digest, "content": content}, indent=1, sort_keys=True))
    return path


def log_path(out_dir: str | Path, shard: str) -> Path:
    """Where the log of a shard (its failures, timings and the digest that made it) is kept."""
    return Path(out_dir) / "logs" / f"{Path(shard).stem}.json"


def verify_shard(out_dir: str | Path, name: str, digest: str) -> str | None:
    """None if shard ``name`` in ``out_dir`` verifies (see the module docstring), else the reason it does not."""
    out_dir = Path(out_dir)
    path, log = out_dir / name, log_path(out_dir, name)
    if not path.exists():
        return "missing"
    if not log.is_file():
        return "no log (not written by this build machinery)"
    try:
        entry = json.loads(log.read_text())
        expected, made_by = int(entry["num_samples"]), entry.get("config_digest")
    except (ValueError, KeyError, TypeError) as e:
        return f"unreadable log {log.name} ({type(e).__name__}: {e})"
    if made_by != digest:
        return f"made by another config (digest {made_by} != {digest})"
    try:
        found = count_samples(path)
    except ValueError as e:
        return str(e)
    if found != expected:
        return f"holds {found} samples, its log says {expected}"
    return None
