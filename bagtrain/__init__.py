"""Training and inference for BAG's multiview and ControlNet models (diffusers + accelerate).

Classes are exported lazily (``bagtrain.GlobalCondition`` ...) so that a saved pipeline's
``model_index.json`` entry ``["bagtrain", "GlobalCondition"]`` resolves without importing every
module at ``import bagtrain``.
"""

_EXPORTS = {
    "GlobalCondition": "bagtrain.models.global_condition",
    "ReferenceUNet": "bagtrain.models.reference_unet",
    "MultiviewPipeline": "bagtrain.pipelines.multiview",
    "BodyAlignedMultiviewPipeline": "bagtrain.pipelines.body_aligned",
}


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'bagtrain' has no attribute {name!r}")
