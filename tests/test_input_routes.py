"""The input routes' contract (bagtrain/dress/routes.py) agrees with the docs, the console commands and the
configs: every route's command is installed and its config composes and instantiates, every model a user
downloads is named in docs/input_routes.md."""

from __future__ import annotations

import importlib
import tomllib

import pytest
from hydra.utils import instantiate

from bagtrain.dress.routes import ROUTES
from conftest import REPO, compose

DOC = (REPO / "docs" / "input_routes.md").read_text()
SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]


@pytest.mark.parametrize("route", ROUTES, ids=[r.case for r in ROUTES])
def test_route_contract_matches_docs_and_commands(route):
    assert [r.case for r in ROUTES] == ["a", "b", "c", "d"]
    for command in {part.strip().split()[0] for part in route.command.split(";") if part.strip().startswith("bag-")}:
        module, func = SCRIPTS[command].split(":")
        assert callable(getattr(importlib.import_module(module), func)), command
        assert f"`{command}" in DOC or f"{command} " in DOC, command
    importlib.import_module(route.module)
    for hub in route.downloads:
        assert hub.split(" (")[0].split(",")[0].split()[-1] in DOC, hub
    assert f"## ({route.case})" in DOC


@pytest.mark.parametrize("name, overrides", [("fit_photo", []), ("sketch", []), ("assemble", ["tryon.write=true"]),
                                             ("dress", ["matting=grounded_sam", "tryon=x.json"])])
def test_route_configs_compose_and_instantiate(name, overrides, tmp_path):
    from synthetic_smplx import make_synthetic_smplx

    extra = []
    if name == "fit_photo":
        make_synthetic_smplx(tmp_path / "smplx")
        extra = [f"body.model.model_dir={tmp_path / 'smplx'}"]
    cfg = compose(name, overrides + extra)
    matting = instantiate(cfg.matting)
    if name == "sketch":
        gen = instantiate(cfg.generator)
        assert gen.size == 1024 and cfg.mask_from == "matting"
        with pytest.raises(ValueError, match="set generator.sdxl=DIR"):
            gen.check()
    if name in ("fit_photo", "sketch", "dress") and "grounded_sam" in cfg.matting._target_:
        assert matting.text() == {"fit_photo": "shirt", "sketch": "shirt", "dress": "clothing"}[name]
        with pytest.raises(ValueError, match="set matting.detector=DIR"):
            matting.check()
