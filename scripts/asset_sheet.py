"""Render one asset (or an outfit) retargeted onto 6 sampled anny bodies into one PNG sheet.

    python scripts/asset_sheet.py --asset makehuman/male_casualsuit02 --out out/sheets/suit.png
    python scripts/asset_sheet.py --asset builtin/skirt --source builtin --out out/sheets/skirt.png
    python scripts/asset_sheet.py --source builtin --asset builtin/tshirt --asset builtin/trousers \
        --asset builtin/shoes --asset builtin/haircap --out out/sheets/outfit.png   # layered by z_depth

Shaded with the exact ray caster (:mod:`bagdata.render.raycast`): body grey, asset in its colour, a
headlight plus ambient term. Each column is one body: its phenotypes, arm pose and the largest
inside fraction of its assets are printed under it.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate

from bagdata.cli.app import compose_config

BODY_GREY = np.array([0.78, 0.76, 0.74])


def shaded_view(vertices: np.ndarray, faces: np.ndarray, face_color: np.ndarray, view: int,
                resolution: int) -> np.ndarray:
    """One rig view of a coloured mesh, headlight-shaded on white.

    vertices: (V, 3) metres, world frame; faces: (F, 3); face_color: (F, 3) RGB in [0, 1].
    Returns (resolution, resolution, 3) uint8.
    """
    from bagdata import conventions as C
    from bagdata.render.raycast import cast_view

    hits = cast_view(vertices, faces, view, resolution)
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    towards_camera = C.view_rotation(view)[2]
    m = hits.mask
    lam = np.abs(fn[hits.face[m]] @ towards_camera)
    img = np.ones((resolution, resolution, 3)) * np.asarray(C.BACKGROUND_RGB)
    img[m] = face_color[hits.face[m]] * (0.35 + 0.65 * lam[:, None])
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--asset", required=True, action="append", help="asset id (repeat for an outfit)")
    ap.add_argument("--source", choices=["makehuman", "builtin"], default="makehuman",
                    help="which conf/assets/*.yaml library holds it")
    ap.add_argument("--out", required=True, help="PNG path")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resolution", type=int, default=320, help="pixels per view")
    ap.add_argument("--override", action="append", default=[], help="Hydra override for the assets config")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)

    body_cfg = compose_config("bodies")
    asset_cfg = compose_config(f"assets/{args.source}", args.override)
    model = instantiate(body_cfg.body.model)
    lib_cfg = asset_cfg.assets.library
    library = instantiate(lib_cfg, builtin={"body_model": model}) if args.source == "builtin" else instantiate(lib_cfg)
    assets = [library[a] for a in args.asset]
    retargeter = instantiate(asset_cfg.assets.retargeter)(body_model=model)

    from bagdata.body.sampling import sample_bodies

    params = sample_bodies(model, instantiate(body_cfg.body.shape_sampler), instantiate(body_cfg.body.pose_sampler),
                           6, seed=args.seed)
    with torch.no_grad():
        bodies = model.forward_params(params)
    from bagdata.retarget_outfit import retarget_outfit

    skin = bodies.skin_faces.numpy()
    panels, labels = [], []
    for i, p in enumerate(params):
        outfit = retarget_outfit(retargeter, assets, bodies, i)
        verts, faces, owner = outfit.merged()
        colors = np.stack([it.color for it in outfit.items])[owner]
        verts = np.concatenate([bodies.vertices[i].numpy(), verts])
        faces = np.concatenate([skin, faces + bodies.vertices.shape[1]])
        color = np.concatenate([np.tile(BODY_GREY, (len(skin), 1)), colors])
        panels.append([shaded_view(verts, faces, color, v, args.resolution) for v in (0, 2)])
        pheno = [f"{k[:3]} {v:.2f}" for k, v in zip(model.shape_labels, p.shape)]
        inside = max(it.retargeted.quality.inside_fraction for it in outfit.items)
        labels.append(f"{' '.join(pheno[:3])}\n{' '.join(pheno[3:])}\n"
                      f"arm {p.arm_lambda:.2f}  inside {100 * inside:.2f}%")
    from bagdata.render.sheets import body_sheet

    names = ", ".join(f"{a.id} ({a.category}, z {a.z_depth})" for a in assets)
    sheet = body_sheet(panels, labels, f"{names} on 6 anny bodies, seed {args.seed}: front / back")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    logging.getLogger(__name__).info("wrote %s (%dx%d)", out, *sheet.size)


if __name__ == "__main__":
    main(sys.argv[1:])
