"""Every config under conf/ composes, and every component in it instantiates."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra.utils import instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf

from conftest import CONF, compose
from synthetic_smplx import make_synthetic_smplx

#: Primary configs: the commands' (conf/*.yaml) and the benchmarks' (conf/bench/*.yaml, composed as bench/NAME).
PRIMARY = sorted([p.stem for p in CONF.glob("*.yaml")] + [f"bench/{p.stem}" for p in (CONF / "bench").glob("*.yaml")])
GROUPS = sorted(p.name for p in CONF.iterdir() if p.is_dir() and p.name != "bench")


def _group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _primaries_using(group: str) -> list[tuple[str, str]]:
    """(primary config, override key) for every primary whose defaults list selects ``group``."""
    users = []
    for name in PRIMARY:
        defaults = OmegaConf.load(CONF / f"{name}.yaml").get("defaults", [])
        for entry in defaults:
            key = next(iter(entry)) if isinstance(entry, (dict, DictConfig)) else str(entry)
            key = key.removeprefix("override ").strip("/")  # /body (a bench config's absolute group): body
            if key.split("@")[0] == group:
                users.append((name, key))
    return users


def _cases():
    cases = [(name, ()) for name in PRIMARY]
    for group in GROUPS:
        for option in _group_options(group):
            for primary, key in _primaries_using(group):
                cases.append((primary, (f"{key}={option}",)))
    return cases


def _extra_overrides(cfg: DictConfig, tmp: Path) -> list[str]:
    """Overrides that point configs needing user files at files the test makes."""
    extra = []
    if OmegaConf.select(cfg, "body.model._target_") == "bagdata.body.smplx_body.SMPLXBody":
        make_synthetic_smplx(tmp / "smplx")
        extra.append(f"body.model.model_dir={tmp / 'smplx'}")
    return extra


def _instantiate_all(node) -> int:
    """Instantiate every ``_target_`` node (outermost first); return how many were built."""
    count = 0
    if isinstance(node, DictConfig):
        if "_target_" in node:
            instantiate(node)
            return 1
        for key in node:
            count += _instantiate_all(node[key])
    elif isinstance(node, ListConfig):
        for item in node:
            count += _instantiate_all(item)
    return count


@pytest.mark.parametrize("primary,overrides", _cases(), ids=lambda x: x if isinstance(x, str) else ",".join(x))
def test_config_composes_and_instantiates(primary, overrides, tmp_path):
    cfg = compose(primary, list(overrides))
    extra = _extra_overrides(cfg, tmp_path)
    if extra:
        cfg = compose(primary, list(overrides) + extra)
    assert _instantiate_all(cfg) > 0, f"{primary} {overrides} holds no component to build"
