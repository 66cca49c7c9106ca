"""``bag-build``'s ``gl_threads``: llvmpipe's rasteriser threads of a worker's GL context, set through
``LP_NUM_THREADS`` only while the renderer opens its context (the pixels do not depend on it:
tests/test_build_bytes.py builds with 0 and 2 threads and compares the bytes)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from bagdata.render.gl_targets import rasteriser_threads

_PROBE = """
import os
from bagdata.render.gl_targets import rasteriser_threads
from bagdata.render import RigRenderer
with rasteriser_threads({threads}):
    renderer = RigRenderer(16)
names = [open(f"/proc/self/task/{{t}}/comm").read().strip() for t in os.listdir("/proc/self/task")]
print(sum(n.startswith("llvmpipe") for n in names), renderer.gl_renderer())
renderer.close()
"""


def test_the_environment_is_set_inside_the_block_only(monkeypatch):
    monkeypatch.setenv("LP_NUM_THREADS", "7")
    with rasteriser_threads(0):
        assert os.environ["LP_NUM_THREADS"] == "0"
    assert os.environ["LP_NUM_THREADS"] == "7"
    with rasteriser_threads(None):  # the caller's own setting stays
        assert os.environ["LP_NUM_THREADS"] == "7"
    monkeypatch.delenv("LP_NUM_THREADS")
    with rasteriser_threads(3):
        assert os.environ["LP_NUM_THREADS"] == "3"
    assert "LP_NUM_THREADS" not in os.environ


@pytest.mark.parametrize("bad", [-1, 1.5, "2", True])
def test_bad_thread_counts_are_refused(bad):
    with pytest.raises(ValueError, match="gl_threads"), rasteriser_threads(bad):
        pass


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads through /proc")
@pytest.mark.parametrize("threads", [0, 2])
def test_a_renderer_opened_in_the_block_gets_that_many_rasteriser_threads(threads):
    env = {k: v for k, v in os.environ.items() if k != "LP_NUM_THREADS"}
    env["PYOPENGL_PLATFORM"] = "egl"
    out = subprocess.run([sys.executable, "-c", _PROBE.format(threads=threads)], env=env, capture_output=True,
                         text=True, timeout=300, check=True).stdout.split(None, 1)
    if not out[1].startswith("llvmpipe"):
        pytest.skip(f"GL renderer {out[1].strip()!r} is not llvmpipe")
    assert int(out[0]) == threads
