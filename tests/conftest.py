"""Shared test fixtures. Every test runs on CPU, offline, with small data in tmp_path."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ["HF_HUB_OFFLINE"] = "1"  # no model or data download at test time
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
#: The real CC0 MakeHuman assets, beside the repository (never copied into it); ``--makehuman-dir`` overrides.
MAKEHUMAN_DIR = REPO.parent / "shared" / "assets" / "makehuman"
#: Why a test that needs the real MakeHuman library is skipped, and how to get the library.
MAKEHUMAN_HOWTO = ("get it from the public makehumancommunity/makehuman-assets repository (its folder base/, which "
                   "holds clothes/ and hair/), then pass --makehuman-dir=PATH/base to pytest (bag-build takes "
                   "assets=makehuman assets.dir=PATH/base)")


def pytest_addoption(parser):
    parser.addoption("--makehuman-dir", default=str(MAKEHUMAN_DIR),
                     help="folder of the real MakeHuman assets (clothes/, hair/); tests that need it skip when absent")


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
def makehuman_dir(request) -> Path:
    """The real MakeHuman library (``--makehuman-dir``, default ``../shared/assets/makehuman``); skips when absent."""
    folder = Path(request.config.getoption("--makehuman-dir")).expanduser()
    if not (folder / "clothes").is_dir():
        pytest.skip(f"the MakeHuman asset library is not at {folder}: {MAKEHUMAN_HOWTO}")
    return folder


@pytest.fixture(scope="session")
def synthetic_makehuman_dir(tmp_path_factory) -> Path:
    """A MakeHuman-layout folder the tests write themselves (tests/synthetic_mhclo.py): clothes/ and hair/
    with .mhclo + .obj + .mhmat (+ a generated texture) registered to anny's hm08 base mesh."""
    from synthetic_mhclo import write_synthetic_library

    return write_synthetic_library(tmp_path_factory.mktemp("synthetic_makehuman"))
