"""Scripts and library users compose the packaged configs (``pkg://bag_conf``), never ``REPO/conf`` by path;
what the benches share lives in library code."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from omegaconf import OmegaConf

from bagdata.assets.library import load_makehuman_entries, makehuman_entries
from bagdata.cli.app import compose_config
from conftest import REPO, compose

from test_configs import PRIMARY  # noqa: E402 - the commands' and the benchmarks' primary configs


@pytest.mark.parametrize("name", PRIMARY)
def test_compose_config_is_the_folder_composition(name):
    """The packaged composition equals the one of the checkout's conf/ folder (the tests' oracle)."""
    assert OmegaConf.to_container(compose_config(name)) == OmegaConf.to_container(compose(name))


def test_compose_config_takes_overrides_and_needs_no_checkout_cwd(tmp_path):
    assert compose_config("build", ["num_samples=3"]).num_samples == 3
    code = "from bagdata.cli.app import compose_config; print(compose_config('bodies').body.model._target_)"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.stdout.strip() == "bagdata.body.anny_body.AnnyBody"


def test_no_script_reads_conf_by_path_or_imports_another_script():
    """A script composes through compose_config (bench_build.py only for a baseline checkout's own conf/)."""
    for path in sorted((REPO / "scripts").glob("*.py")):
        text = path.read_text()
        assert "sys.path.insert" not in text and "sys.path.append" not in text, path.name
        if path.name != "bench_build.py":
            assert "initialize_config_dir" not in text and '/ "conf"' not in text, path.name


def test_makehuman_entries_and_their_assets(synthetic_makehuman_dir, tmp_path):
    entries = makehuman_entries(synthetic_makehuman_dir)
    on_disk = sorted(f"{kind}/{d.name}" for kind in ("clothes", "hair")
                     for d in (synthetic_makehuman_dir / kind).iterdir() if list(d.glob("*.mhclo")))
    assert entries == on_disk and entries
    assets = load_makehuman_entries([*entries, "helper/tights"], synthetic_makehuman_dir)
    assert list(assets) == entries  # helper shells are not assets of the folder
    assert all(a.num_vertices > 0 for a in assets.values())
    assert makehuman_entries(tmp_path) == []
    with pytest.raises(ValueError, match="clothes/nothing"):
        load_makehuman_entries(["clothes/nothing"], synthetic_makehuman_dir)
