"""``bag-bodies``: sample N bodies, write their meshes and a preview sheet coloured by canonical XYZ.

    bag-bodies                              # 8 anny bodies into out/bodies
    bag-bodies num_bodies=20 seed=3 out_dir=/tmp/b body=smplx body.model.model_dir=/path/to/smplx
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import trimesh
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from bagdata import checks
from bagdata import conventions as C
from bagdata.body.sampling import sample_bodies
from bagdata.cli.app import hydra_app
from bagdata.render.sheets import body_sheet, canonical_view

logger = logging.getLogger(__name__)


def describe(labels: tuple[str, ...], shape: tuple[float, ...], arm_lambda: float) -> str:
    """Two short label lines for a body: its first shape values and its arm pose."""
    parts = [f"{l[:3]}={v:.2f}" for l, v in list(zip(labels, shape))[:6]] + [f"lam={arm_lambda:.2f}"]
    return "\n".join(" ".join(parts[i:i + 3]) for i in range(0, len(parts), 3))


def run(cfg: DictConfig) -> Path:
    checks.as_int(cfg.num_bodies, "num_bodies", lo=1)
    checks.as_int(cfg.seed, "seed", lo=0)
    checks.as_resolution(cfg.preview_resolution, "preview_resolution")
    checks.one_of(cfg.mesh_format, "mesh_format", ("ply", "glb"))
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = instantiate(cfg.body.model)
    params = sample_bodies(model, instantiate(cfg.body.shape_sampler), instantiate(cfg.body.pose_sampler),
                           n=int(cfg.num_bodies), seed=int(cfg.seed))
    canonical = model.canonical_xyz().numpy()
    faces = model.skin_faces.numpy()
    panels, labels, records = [], [], []
    for i, p in enumerate(tqdm(params, desc="bodies", unit="body")):
        out = model.forward_params([p])
        verts = out.vertices[0].numpy()
        if not C.inside_rig_window(verts[model.skin_vertex_mask.numpy()]):
            logger.warning("body %d (%s) leaves the rig window; views will crop it", i, p)
        mesh = trimesh.Trimesh(verts, faces, vertex_colors=(canonical * 255).astype(np.uint8), process=False)
        mesh.remove_unreferenced_vertices()
        path = out_dir / f"body_{i:04d}.{cfg.mesh_format}"
        mesh.export(path)
        records.append({"file": path.name, **p.to_dict()})
        res = int(cfg.preview_resolution)
        panels.append([canonical_view(verts, faces, canonical, C.view_index(v), res) for v in ("front", "left")])
        labels.append(describe(model.shape_labels, p.shape, p.arm_lambda))
    (out_dir / "bodies.json").write_text(json.dumps(
        {"units": C.UNITS, "up": C.UP_AXIS, "forward": C.FORWARD_AXIS, "seed": int(cfg.seed), "bodies": records},
        indent=2))
    sheet = body_sheet(panels, labels, f"{model.name}: {len(params)} bodies, seed {cfg.seed} "
                                       f"(top: front view, bottom: left view; colour = canonical XYZ)")
    sheet.save(out_dir / "preview.png")
    logger.info("wrote %d bodies and %s", len(params), out_dir / "preview.png")
    return out_dir


@hydra_app("bodies")
def main(cfg: DictConfig) -> None:
    logger.info("config:\n%s", OmegaConf.to_yaml(cfg))
    run(cfg)


if __name__ == "__main__":
    main()
