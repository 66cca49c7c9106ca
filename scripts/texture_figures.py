"""Figures of bag-dress's textured asset: asset.glb rendered in the four rig views (as a glTF viewer
skins it, unlit: the base colour) with its baked texture and with its vertex colours, against the
input views of the oracle sample it was dressed from.

    python scripts/texture_figures.py --run out/dress --shard out/build/test-000000.tar [--key KEY]

Prints per view and the mean: PSNR (dB, RGB on white, whole window), PSNR inside the pixels both
cover, and the IoU of the rendered and the input coverage.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from bagdata import conventions as C
from bagdata.metrics.image import iou, psnr
from bagdata.render.raycast import cast_view
from bagdata.shards import read_shard
from bagtrain.dress.gltf_read import read_glb, skinned_positions
from bagtrain.dress.texture_bake import _sample
from bagtrain.dress.views import oracle_sample

log = logging.getLogger("texture_figures")


def render(glb, node: str, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(textured (4, R, R, 3), vertex-coloured (4, R, R, 3), coverage (4, R, R)) on white, unlit."""
    v, f = skinned_positions(glb, node)
    prim = glb.gltf["meshes"][glb.gltf["nodes"][glb.node_index(node)]["mesh"]]["primitives"][0]
    attrs = prim["attributes"]
    colors = glb.accessor(attrs.get("COLOR_0", attrs.get("_COLOR_0")))[:, :3]
    tex = None
    if "TEXCOORD_0" in attrs:
        mat = glb.gltf["materials"][prim["material"]]["pbrMetallicRoughness"]
        image = glb.gltf["images"][glb.gltf["textures"][mat["baseColorTexture"]["index"]]["source"]]
        view = glb.gltf["bufferViews"][image["bufferView"]]
        import io

        png = glb.binary[view.get("byteOffset", 0):view.get("byteOffset", 0) + view["byteLength"]]
        tex = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float64) / 255.0
        uv = glb.accessor(attrs["TEXCOORD_0"]).astype(np.float64)
    textured = np.ones((4, resolution, resolution, 3))
    flat = np.ones((4, resolution, resolution, 3))
    mask = np.zeros((4, resolution, resolution), bool)
    for k in range(4):
        hits = cast_view(v, f, k, resolution)
        m = hits.mask
        mask[k] = m
        flat[k][m] = hits.interpolate(f, colors)[m]
        if tex is not None:
            t = hits.interpolate(f, uv)[m] * tex.shape[0]
            textured[k][m] = _sample(tex, t[:, 0], t[:, 1])
    return textured, flat, mask


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="a bag-dress out_dir (asset.glb, report.json)")
    ap.add_argument("--shard", type=Path, required=True, help="the test shard its oracle views came from")
    ap.add_argument("--key", default=None, help="the sample (default: the run's views.key, else the first)")
    ap.add_argument("--node", default="asset", help="the layer's node in asset.glb")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    report = json.loads((args.run / "report.json").read_text())
    key = args.key or report["inputs"]["views"].get("key")
    samples = [s for s in read_shard(args.shard) if key is None or s["__key__"] == key]
    if not samples:
        raise SystemExit(f"error: no sample {key!r} in {args.shard}: pass --key with one of its keys")
    sample = oracle_sample(samples[0], str(args.shard))
    views = np.asarray(sample.views, np.float64)
    res = views.shape[1]
    target = C.composite_on_background(views)[..., :3]
    target_mask = views[..., 3] > 0.5
    textured, flat, mask = render(read_glb(args.run / "asset.glb"), args.node, res)
    both = mask & target_mask
    rows = {}
    for name, img in (("texture", textured), ("vertex colours", flat)):
        whole = psnr(torch.from_numpy(img), torch.from_numpy(target)).numpy()
        inner = [float(-10 * np.log10(np.mean((img[k][both[k]] - target[k][both[k]]) ** 2))) for k in range(4)]
        rows[name] = (whole, np.asarray(inner))
    cover = iou(torch.from_numpy(mask), torch.from_numpy(target_mask)).numpy()
    print(f"sample {sample.key}, {res} px views; PSNR dB whole window / inside both masks; IoU of coverage")
    print(f"{'':16s}" + "".join(f"{n:>16s}" for n in ("front", "left", "back", "right", "mean")))
    for name, (whole, inner) in rows.items():
        cells = [f"{w:6.2f} / {i:6.2f}" for w, i in zip(whole, inner)] + [f"{whole.mean():6.2f} / {inner.mean():6.2f}"]
        print(f"{name:16s}" + "".join(f"{c:>16s}" for c in cells))
    print(f"{'IoU':16s}" + "".join(f"{c:16.4f}" for c in [*cover, cover.mean()]))


if __name__ == "__main__":
    main()
