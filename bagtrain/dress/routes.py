"""The four ways to get bag-dress's input pair (paper section 3.4, Fig. 6), their contract in one place.

Every route ends with the same pair, which is what ``bag-dress`` reads:

* ``body.json``: a :class:`bagdata.body.BodyParams` (``model``, ``shape``, ``arm_lambda`` in [0, 1]
  of the rig's T-to-A family), standing in the world frame of :mod:`bagdata.conventions`;
* ``input.png``: the wearable alone (RGBA, alpha = coverage; ``mask.png`` beside it) in the rig's
  **front window** on that body (:mod:`bagtrain.dress.front_window`: the orthographic view from +Z
  of the square ``RIG_CENTER +- RIG_HALF_EXTENT``, pixel (row, col) as
  :func:`bagdata.conventions.project` with view 0).

======  =====================  ===============================================================
route   command                what goes in, in which frame
======  =====================  ===============================================================
(a)     ``bag-fit-photo``      a photo (its own pixels) + an external SMPL-X fit of it (.npz/.json:
                               betas, global_orient, body_pose, transl, K; OpenCV camera frame)
(b)     ``bag-sketch``         a sketch drawn over ``body_front.png`` (bag-assemble's render, the
                               front window) -> SDXL + T2I-Adapter -> the image, same window
(c)     ``bag-assemble tryon.write=true``, then ``bag-dress tryon=... image=...``: the try-on tool's
                               output in the framing of ``tryon.json`` (a portrait crop of the front view)
(d)     ``bag-assemble``       garment images placed by hand (metres) or by category on the body
======  =====================  ===============================================================

In (a)-(c) the garment is segmented (``matting=grounded_sam``: Grounding DINO + SAM, or a mask file
from any segmenter); only (a) estimates the body, (b)-(d) are given it. :data:`ROUTES` lists the
same as data (the docs' table, ``docs/input_routes.md``, is checked against it).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Route:
    """One way to bag-dress's input: the paper's ``case`` letter, its ``name``, the ``command`` a user
    runs (placeholder paths), what goes in (``inputs``, each with its frame), what comes out
    (``outputs``), the models a user downloads (``downloads``: hub names) and the library ``module``."""

    case: str
    name: str
    command: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    downloads: tuple[str, ...]
    module: str


SEGMENTERS = ("IDEA-Research/grounding-dino-tiny (or -base)", "facebook/sam-vit-base (or -large, -huge)")
PAIR = ("input.png (RGBA, the garment alone in the front window)", "mask.png", "body.json (BodyParams)")

ROUTES = (
    Route("a", "photo + fitted body",
          "bag-fit-photo photo=PHOTO.jpg params=FIT.npz body.model.model_dir=SMPLX_DIR matting.detector=DINO_DIR "
          "matting.segmenter=SAM_DIR category=top",
          ("photo: any size, its own pixels", "params: .npz/.json (never a pickle): betas, global_orient, body_pose "
           "(axis-angle), transl (m), K or focal_length [+ principal_point] - OpenCV camera frame, pixel centres at "
           "integers"),
          PAIR + ("window_photo.png", "route.json (arm_lambda found, similarity, segmentation)"),
          ("SMPL-X model files (smpl-x.is.tue.mpg.de, MPI licence)", "an SMPL-X estimator, e.g. PyMAF-X",
           *SEGMENTERS),
          "bagtrain.dress.photo_route"),
    Route("b", "sketch -> image",
          "bag-sketch assembled=ASSEMBLE_DIR sketch=SKETCH.png generator.sdxl=SDXL_DIR generator.adapter=ADAPTER_DIR "
          "matting.detector=DINO_DIR matting.segmenter=SAM_DIR category=top",
          ("assembled: a bag-assemble out_dir (body_front.png in the front window, body.json)",
           "sketch: strokes (RGBA) or a drawing over body_front.png, its size, the front window"),
          PAIR + ("condition.png", "generated.png", "route.json"),
          ("stabilityai/stable-diffusion-xl-base-1.0", "TencentARC/t2i-adapter-sketch-sdxl-1.0", *SEGMENTERS),
          "bagtrain.dress.sketch_route"),
    Route("c", "virtual try-on",
          "bag-assemble body.seed=3 tryon.write=true out_dir=ASSEMBLE_DIR; (try-on tool on tryon_person.png); "
          "bag-dress tryon=ASSEMBLE_DIR/tryon.json image=RESULT.png matting=grounded_sam matting.detector=DINO_DIR "
          "matting.segmenter=SAM_DIR category=top views=...",
          ("tryon_person.png: 768 x 1024, the body's front view, centred, its height (or arm span, if wider) 90 % "
           "of the image's",
           "the try-on result: that size or the same aspect, the same framing (tryon.json)"),
          ("bag-dress's outputs on the body of tryon.json",),
          ("a virtual try-on tool, e.g. Kwai-Kolors/Kolors-Virtual-Try-On", *SEGMENTERS),
          "bagtrain.dress.tryon"),
    Route("d", "manual assembly",
          "bag-assemble body.seed=3 'garments=[{image: SHIRT.png, category: top}]' out_dir=ASSEMBLE_DIR",
          ("garment images: RGBA or RGB on a plain background, placed by category or by hand (metres)",),
          PAIR + ("composite.png", "body_front.png", "layout.json"),
          (),
          "bagtrain.dress.assemble"),
)
