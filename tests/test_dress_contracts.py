"""bag-dress's stages meet through typed contracts: the ViewSource, Matting and Reconstructor bases, frozen
results with typed fields; nothing is guessed with hasattr or read from a ``_target_`` string."""

from __future__ import annotations

import ast
import dataclasses

import pytest
from hydra.utils import instantiate

from bagtrain.dress import pipeline
from bagtrain.dress.matting import BackgroundMatting, ExternalMatting, Matting
from bagtrain.dress.pipeline import Dresser, LayerRequest
from bagtrain.dress.segmentation import GroundedSamMatting
from bagtrain.dress.views import FileViews, ModelViews, OracleViews, PredictionViews, ViewSource
from bagtrain.recon.base import Reconstructor
from conftest import REPO, compose


def test_no_field_of_a_stage_result_is_an_object():
    """Every field names its type (the annotations as written: ``from __future__ import annotations``)."""
    for cls in (pipeline.LayerRequest, pipeline.PreparedLayer, pipeline.Prepared, pipeline.LayerResult,
                pipeline.DressResult):
        for f in dataclasses.fields(cls):
            assert f.type not in ("object", object) and "object]" not in str(f.type), f"{cls.__name__}.{f.name}"


def test_dress_code_guesses_no_capability_and_mutates_no_stage():
    """No hasattr(...) guesses, no ``_target_`` strings read, no stage attribute set after building."""
    for path in ("bagtrain/dress/pipeline.py", "bagtrain/cli/dress.py", "bagtrain/dress/tryon.py"):
        tree = ast.parse((REPO / path).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "hasattr":
                pytest.fail(f"{path}:{node.lineno}: hasattr")
            if isinstance(node, ast.Attribute) and node.attr == "_target_":
                pytest.fail(f"{path}:{node.lineno}: reads _target_")
            if isinstance(node, ast.Assign):
                for t in node.targets:
                    if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "dresser":
                        pytest.fail(f"{path}:{node.lineno}: sets dresser.{t.attr}")


def test_layer_requests_take_view_sources_only():
    with pytest.raises(ValueError, match="layer asset: its views must come from a ViewSource"):
        LayerRequest("asset", "views.png")
    assert LayerRequest("asset", FileViews(path="tile.png")).views.from_image is False


def test_view_sources_say_whether_they_make_views_from_the_image():
    assert ModelViews.from_image and issubclass(ModelViews, ViewSource)
    for cls in (FileViews, OracleViews, PredictionViews):
        assert issubclass(cls, ViewSource) and not cls.from_image


def test_every_matting_has_the_base_contract():
    for cls in (BackgroundMatting, ExternalMatting, GroundedSamMatting):
        assert issubclass(cls, Matting)
    plain = BackgroundMatting()
    assert plain.check() is None and plain.report() is None and not plain.segments_by_prompt
    assert GroundedSamMatting.segments_by_prompt


def test_the_dresser_refuses_stages_of_another_kind():
    cfg = compose("dress", ["views=oracle"])
    stages = {"body_model": None, "matting": instantiate(cfg.matting), "reconstructor": instantiate(cfg.recon),
              "fitter": None, "surface": None, "resolver": None}
    assert isinstance(stages["reconstructor"], Reconstructor)
    Dresser(**stages)  # the configured stages are accepted
    with pytest.raises(ValueError, match="matting: .* is not a Matting"):
        Dresser(**{**stages, "matting": lambda views: views})
    with pytest.raises(ValueError, match="recon: .* is not a Reconstructor"):
        Dresser(**{**stages, "reconstructor": object()})
