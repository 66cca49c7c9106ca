"""The inference half of BAG: an image of a wearable and a body -> a dressed, body-aligned 3D asset.

``bag-dress`` (:mod:`bagtrain.cli.dress`, ``conf/dress.yaml``) runs these stages, one module each,
every stage a small component with a frozen result and its seconds:

1. inputs (:mod:`~bagtrain.dress.inputs`): the image (RGBA, RGB + mask, RGB on a plain
   background) and the body (BodyParams JSON, a seed, an SMPL-X parameters file), checked first;
2. views (:mod:`~bagtrain.dress.views`): a body-aligned multiview pipeline, a test sample's
   ground truth (oracle) or files from another generator;
3. matting (:mod:`~bagtrain.dress.matting`): per-view alpha for views on white;
4. reconstruction (:mod:`bagtrain.recon`) and the Sim(3) fit (:mod:`bagtrain.fit`);
5. one wearable surface (:mod:`~bagtrain.dress.wearable_surface`): the caps that cut through the body dropped,
   the holes that are no openings filled (:mod:`~bagtrain.dress.openings`), remeshed to a face budget;
6. penetration (:mod:`bagtrain.penetration`): all layers against the body, inner to outer;
7. rigging (:mod:`~bagtrain.dress.rigging`): skinning weights from the body, re-posing;
8. outputs (:mod:`~bagtrain.dress.outputs`): GLB scenes, pictures, ``report.json``.

``bag-assemble`` (:mod:`~bagtrain.dress.assemble`) places garment images on the body's front view
to make the input image.
"""

from bagtrain.dress.pipeline import Dresser, DressResult, LayerRequest

__all__ = ["DressResult", "Dresser", "LayerRequest"]
