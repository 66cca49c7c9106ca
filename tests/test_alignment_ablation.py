"""The alignment ablation (paper §4, Fig. 8): recon=unit_cube hands the visual hull over in its own unit
cube; the Sim(3) fit places it again; the penetration solve clears it of the body. Checked on a real tiny
test sample (a t-shirt on anny) with its oracle views, and the pure maths against exact inverses."""

from __future__ import annotations

import numpy as np
import pytest
from hydra.utils import instantiate

from bagdata.metrics.shape import ShapeMetrics
from bagtrain.cli.dress import build_dresser
from bagtrain.dress.alignment_ablation import ALIGNMENT_STEPS, alignment_steps, undo_fit
from bagtrain.dress.views import OracleViews
from bagtrain.recon.unit_cube import UnitCubeReconstruction, to_unit_cube
from conftest import compose
from route_shards import write_tee_shard



def test_undo_fit_and_unit_cube_are_exact():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    moved = 1.7 * v @ rot.T + [0.3, -2.0, 5.0]
    np.testing.assert_allclose(undo_fit(moved, 1.7, rot, np.array([0.3, -2.0, 5.0])), v, atol=1e-12)
    cube = to_unit_cube(v * [3.0, 1.0, 0.5] + 9.0)
    lo, hi = cube.min(0), cube.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
    assert (hi - lo).max() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="no extent"):
        to_unit_cube(np.ones((4, 3)))
    with pytest.raises(ValueError, match="recon.inner"):
        UnitCubeReconstruction(inner="visual_hull")


@pytest.fixture(scope="module")
def tee_sample(tmp_path_factory):
    return OracleViews(shard=str(write_tee_shard(tmp_path_factory.mktemp("ablation_shard"))[0]))


def test_the_fit_places_the_unit_cube_hull_and_the_solve_clears_it(tee_sample):
    cfg = compose("dress", ["recon=unit_cube", "recon.inner.grid_resolution=96", "samples_per_m2=5000"])
    dresser = build_dresser(cfg)
    dresser.rigger = None
    steps = alignment_steps(dresser, tee_sample, ShapeMetrics(num_points=20000), samples_per_m2=5000)
    assert tuple(s.step for s in steps) == ALIGNMENT_STEPS
    handed, fitted, solved = steps
    assert handed.cd_cm > 30 and handed.view_iou < 0.3  # a unit cube at the origin: nowhere near the body
    assert fitted.cd_cm < 2.0 and fitted.view_iou > 0.8
    assert solved.inside_pct == 0.0 and solved.cd_cm < 2.0
    dresser.reconstructor = instantiate(compose("dress", ["recon.grid_resolution=96"]).recon)
    with pytest.raises(ValueError, match="unit_cube"):
        alignment_steps(dresser, tee_sample, ShapeMetrics(num_points=2000))
