"""Shared test fixtures. Every test runs on CPU, offline, with small data in tmp_path."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ["HF_HUB_OFFLINE"] = "1"  # no model or data download at test time
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
#: The real CC0 MakeHuman assets, beside the repository (never copied into it).
MAKEHUMAN_DIR = REPO.parent / "shared" / "assets" / "makehuman"


def compose(config_name: str, overrides: list[str] | None = None):
    """Compose a Hydra config from conf/ (no app run, no working-directory change)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return hydra_compose(config_name=config_name, overrides=overrides or [])


@pytest.fixture(scope="session")
def anny_body():
    """The default anny body, built from conf/body/anny.yaml (cached between runs)."""
    from hydra.utils import instantiate

    cfg = compose("bodies")
    return instantiate(cfg.body.model)


@pytest.fixture(scope="module")
def one_torch_thread():
    """Run a module's tiny models on one torch thread (thread start-up costs more than it gives)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.fixture(scope="session")
def makehuman_dir() -> Path:
    if not MAKEHUMAN_DIR.is_dir():
        pytest.fail(f"the MakeHuman asset folder {MAKEHUMAN_DIR} is missing")
    return MAKEHUMAN_DIR
