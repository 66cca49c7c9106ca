"""A preview sheet of textured MakeHuman assets, the textures generated (the real ones live in Git LFS).

    python scripts/textured_sheet.py --makehuman-dir ../shared/assets/makehuman --out docs/images/textured_assets.png

Copies the library's ``.mhclo``/``.obj``/``.mhmat`` files into a temporary folder, writes a generated
texture under the name each material's ``diffuseTexture`` gives (a checker of the asset's thumbnail colour
with a UV-gradient tint, so the UV layout shows), loads that folder as ``bag-build`` does
(``conf/assets/makehuman.yaml``), retargets each asset onto one anny body and renders its front and back
views with the dataset renderer (``conf/render/default.yaml``, textures through the UVs), each cropped to
the asset.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image



def generated_texture(color: np.ndarray, size: int = 256, squares: int = 8) -> np.ndarray:
    """(size, size, 3) uint8: a checker (``squares`` per side) of ``color`` and its darker shade, tinted
    red along u and blue along v."""
    t = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(t, 1.0 - t)
    check = ((np.floor(u * squares) + np.floor(v * squares)) % 2)[..., None]
    base = np.asarray(color, dtype=np.float64)[None, None] * (0.55 + 0.45 * check)
    tint = np.stack([0.35 * u, np.zeros_like(u), 0.35 * v], -1)
    return np.round(np.clip(0.75 * base + tint, 0, 1) * 255).astype(np.uint8)


def copy_with_textures(src: Path, dst: Path, names: list[str] | None) -> int:
    """Copy the assets (all, or those whose folder is in ``names``) with generated textures; returns the count."""
    from bagdata.assets.makehuman import parse_mhclo, read_mhmat, thumbnail_color

    n = 0
    for mhclo in sorted(src.rglob("*.mhclo")):
        if names and mhclo.parent.name not in names:
            continue
        rel = mhclo.parent.relative_to(src)
        shutil.copytree(mhclo.parent, dst / rel, dirs_exist_ok=True)
        header, _ = parse_mhclo(mhclo)
        thumb = mhclo.with_suffix(".thumb")
        color = thumbnail_color(thumb) if thumb.is_file() else None
        color = np.array([0.7, 0.6, 0.5]) if color is None else color
        if header["material"]:
            mhmat = dst / rel / header["material"]
            tex = read_mhmat(mhmat)["diffuseTexture"]
            if tex:
                Image.fromarray(generated_texture(color)).save(mhmat.parent / Path(tex).name)
        n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--makehuman-dir", type=Path, default=None,
                    help="the MakeHuman assets (default: assets.dir of the packaged assets/makehuman config)")
    ap.add_argument("--assets", nargs="*", default=["fedora01", "male_casualsuit02", "female_casualsuit01", "bob02",
                                                    "shoes02", "short02"], help="asset folder names")
    ap.add_argument("--resolution", type=int, default=512, help="pixels per view of the renders (then cropped)")
    ap.add_argument("--out", type=Path, default=Path("docs") / "images" / "textured_assets.png")
    args = ap.parse_args()
    from bagdata.assets import resolve_path
    from bagdata.cli.app import compose_config

    args.makehuman_dir = args.makehuman_dir or resolve_path(compose_config("assets/makehuman").assets.dir)
    if not (args.makehuman_dir / "clothes").is_dir():
        raise SystemExit(f"error: no MakeHuman library at {args.makehuman_dir} (makehumancommunity/makehuman-assets, "
                         f"folder base/)")
    import torch
    from hydra.utils import instantiate
    from PIL import ImageDraw

    from bagdata import conventions as C
    from bagdata.assets.texture import TextureImages, render_mesh_of

    with tempfile.TemporaryDirectory() as tmp:
        lib_dir = Path(tmp) / "makehuman"
        copy_with_textures(args.makehuman_dir, lib_dir, args.assets)
        cfg = compose_config("build", ["assets=makehuman", f"assets.dir={lib_dir}",
                                       f"render.resolution={args.resolution}"])
        body = instantiate(cfg.body.model)
        library = instantiate(cfg.assets.library)
        retargeter = instantiate(cfg.assets.retargeter)(body_model=body)
        renderer = instantiate(cfg.render)
        out = body.forward(body.default_shape()[None], torch.tensor([0.8], dtype=torch.float64))
        images, tiles = TextureImages(), []
        try:
            for asset in library:
                moved = retargeter.retarget(retargeter.bind(asset), out, quality=False)
                mesh = render_mesh_of(asset, moved.vertices, moved.faces, images)
                views = renderer.render_rgb([mesh], views=(0, 2)).rgba
                tiles.append((asset.id.split("/")[-1], asset.texture is not None, views))
        finally:
            renderer.close()
    size = 150
    sheet = Image.new("RGB", (len(tiles) * size, 2 * size + 16), "white")
    draw = ImageDraw.Draw(sheet)
    for i, (name, textured, views) in enumerate(tiles):
        draw.text((i * size + 4, 2), name + ("" if textured else " (no texture)"), fill="black")
        for j, view in enumerate(views):
            alpha = view[..., 3] > 0
            rows, cols = np.nonzero(alpha)
            c, r = (cols.min() + cols.max()) // 2, (rows.min() + rows.max()) // 2
            half = max(cols.max() - cols.min(), rows.max() - rows.min()) // 2 + 4
            rgb = C.composite_on_background(view)
            pad = np.pad(rgb, ((half, half), (half, half), (0, 0)), constant_values=1.0)
            crop = pad[r:r + 2 * half, c:c + 2 * half]
            im = Image.fromarray(np.round(crop * 255).astype(np.uint8)).resize((size - 6, size - 6), Image.LANCZOS)
            sheet.paste(im, (i * size + 3, 16 + j * size + 3))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    sheet.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(args.out, optimize=True)  # a small PNG
    print(f"{len(tiles)} assets ({sum(t[1] for t in tiles)} textured with generated textures), front / back rows: "
          f"{args.out} ({args.out.stat().st_size / 1024:.0f} KiB)")


if __name__ == "__main__":
    main()
