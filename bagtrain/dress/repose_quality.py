"""Re-posing quality of dressed layers (issue #27): each layer bound by a retargeter on the body it was
dressed on, moved onto other arm poses and body shapes, and measured there.

Per layer and target body (a shape and an arm pose lambda, :class:`ReposeFigure`):

* the share of the layer's surface inside the target body (area-weighted surface samples,
  :func:`bagdata.metrics.penetration.surface_figures`), and the same share as dressed, on the input body
  (what the re-pose added is the difference);
* the p99 of the relative edge-length change ``|l' / l - 1|`` from the dressed layer (:func:`edge_change_p99`;
  on another shape it includes the shape change itself);
* the self-intersecting triangle pairs the re-pose added (:func:`bagdata.metrics.intersections.intersecting_pairs`).

The layers come from bag-dress outputs: one run's ``dressed.glb`` and ``report.json``
(:func:`layers_of_run`), or a batch's ``predictions/<key>.ply`` with each sample's body from its shard
(:func:`layers_of_batch`, the demo test split as ``bag-dress views=oracle shards=... split=test`` dressed it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from bagdata.assets.types import Asset
from bagdata.body.base import BodyModel, BodyParams
from bagdata.geometry import edge_strain
from bagdata.metrics.intersections import intersecting_pairs
from bagdata.metrics.penetration import surface_figures
from bagdata.sdf import BodySDF
from bagtrain.dress.pose_correctives import edge_change_p99


@dataclass(frozen=True, eq=False)
class DressedLayer:
    """One dressed layer: ``name`` (run/layer or batch/key), the categories of what it dresses, its
    vertices ``(V, 3)`` metres world frame as dressed on ``body``, faces ``(F, 3)``."""

    name: str
    categories: tuple[str, ...]
    vertices: np.ndarray
    faces: np.ndarray
    body: BodyParams


@dataclass(frozen=True)
class ReposeFigure:
    """One layer on one target: ``shape`` 0 the layer's own body shape, k > 0 the k-th other one;
    ``arm_lambda`` the target pose; ``inside`` the share of the surface inside the target body (0..1),
    ``inside_input`` the share inside the input body as dressed; ``edge_p99`` the p99 of ``|l'/l - 1|``;
    ``added_pairs`` self-intersecting pairs added."""

    layer: str
    categories: tuple[str, ...]
    shape: int
    arm_lambda: float
    inside: float
    inside_input: float
    edge_p99: float
    added_pairs: int


def welded(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with the vertices a UV atlas split along its seams joined again (equal positions)."""
    v, inverse = np.unique(vertices, axis=0, return_inverse=True)
    return v, inverse.reshape(-1)[faces]


def layers_of_run(run: Path) -> list[DressedLayer]:
    """The layers of one ``bag-dress`` out_dir: skinned in the input pose from ``dressed.glb``, welded."""
    from bagtrain.dress.gltf_read import read_glb, skinned_positions

    run = Path(run)
    report = json.loads((run / "report.json").read_text())
    body = BodyParams.from_dict(report["body"])
    glb = read_glb(run / "dressed.glb")
    out = []
    for la in report["layers"]:
        v, f = welded(*skinned_positions(glb, la["name"]))
        out.append(DressedLayer(f"{run.name}/{la['name']}", tuple(la.get("categories", ())), v, f, body))
    return out


def layers_of_batch(batch: Path) -> list[DressedLayer]:
    """The samples a ``bag-dress`` batch dressed (``batch.json``): ``predictions/<key>.ply`` on the body of
    the sample's ``meta.json`` in its shard; ValueError naming the file when one is missing."""
    import trimesh

    from bagdata.shards import read_shard

    batch = Path(batch)
    rows = json.loads((batch / "batch.json").read_text())["samples"]
    metas = {}
    for shard in sorted({r["shard"] for r in rows}):
        for files in read_shard(shard):
            metas[(shard, files["__key__"])] = json.loads(files["meta.json"])
    out = []
    for r in rows:
        ply = batch / "predictions" / f"{r['key']}.ply"
        meta = metas.get((r["shard"], r["key"]))
        if not ply.is_file() or meta is None:
            raise ValueError(f"{batch}: sample {r['key']} has no {ply.name} or no meta.json in {r['shard']}")
        mesh = trimesh.load(ply, process=False)
        body = BodyParams(str(meta["body_model"]), tuple(float(x) for x in meta["shape"]), float(meta["arm_lambda"]))
        out.append(DressedLayer(f"{batch.name}/{r['key']}", tuple(r["categories"]),
                                np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), body))
    return out


def target_bodies(body_model: BodyModel, layer: DressedLayer, shapes: list[tuple[float, ...]],
                  lambdas: tuple[float, ...]):
    """``{(k, lambda): (BodyOutput, index, BodySDF)}`` for the layer's own shape (k = 0) and ``shapes``
    (k >= 1); ``(k, None)``: shape k in the layer's input arm pose (the rest lengths of a corrective solve)."""
    targets = [layer.body.shape] + list(shapes)
    keys = [(k, float(lam)) for k in range(len(targets)) for lam in lambdas]
    keys += [(k, None) for k in range(len(targets))]
    with torch.no_grad():
        outs = body_model.forward_params([BodyParams(layer.body.model, targets[k],
                                                     layer.body.arm_lambda if lam is None else lam) for k, lam in keys])
    return {key: (outs, i, BodySDF.from_body(outs, i)) for i, key in enumerate(keys)}


def repose_figures(retargeter, layer: DressedLayer, targets: dict, category: str = "other",
                   samples_per_m2: float = 20000.0, correctives=None) -> tuple[list[ReposeFigure], float]:
    """The layer bound by ``retargeter`` (a :class:`bagdata.retarget.Retargeter`) and moved onto every
    body of ``targets`` (:func:`target_bodies`); with ``correctives`` (a
    :class:`~bagtrain.dress.pose_correctives.PoseCorrectives`) each skinned pose solved towards the layer's
    edge lengths on that shape in its input pose. Returns the figures and the share of inpainted vertices."""
    asset = Asset(id=layer.name, category=category, z_depth=0, vertices=layer.vertices, faces=layer.faces,
                  color=np.full(3, 0.7), source=layer.name, body=layer.body)
    binding = retargeter.bind(asset)
    before = len(intersecting_pairs(layer.vertices, layer.faces))
    with torch.no_grad():
        source = retargeter.body.forward_params([layer.body])
    inside_input = surface_figures(BodySDF.from_body(source, 0), layer.vertices, layer.faces,
                                   samples_per_m2=samples_per_m2).area_inside_fraction
    figures = []
    for (k, lam), (outs, i, sdf) in targets.items():
        if lam is None:
            continue
        moved = retargeter.retarget(binding, outs, i, quality=False).vertices
        if correctives is not None:
            if k == 0:
                rest = layer.vertices
            else:
                shaped, j, _ = targets[(k, None)]
                rest = retargeter.retarget(binding, shaped, j, quality=False).vertices
            moved = correctives.solve([moved], [rest], [layer.faces], sdf)[0][0]
        fig = surface_figures(sdf, moved, layer.faces, samples_per_m2=samples_per_m2)
        figures.append(ReposeFigure(layer=layer.name, categories=layer.categories, shape=k, arm_lambda=lam,
                                    inside=fig.area_inside_fraction, inside_input=inside_input,
                                    edge_p99=edge_change_p99(layer.vertices, moved, layer.faces),
                                    added_pairs=len(intersecting_pairs(moved, layer.faces)) - before))
    return figures, float(1.0 - binding.matched.mean())


def vertex_stretch(before: np.ndarray, after: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) the largest ``|l' / l - 1|`` over each vertex's edges (0 for a vertex on no edge); before,
    after: ``(V, 3)``; faces ``(F, 3)``."""
    e, change = edge_strain(before, after, faces)
    out = np.zeros(len(before))
    np.maximum.at(out, e[:, 0], change)
    np.maximum.at(out, e[:, 1], change)
    return out


def stretch_colors(stretch: np.ndarray, limit: float = 0.3) -> np.ndarray:
    """(V, 3) RGB in 0..1: white where ``stretch (V,)`` is 0, through orange to red at ``limit`` and above."""
    t = np.clip(np.asarray(stretch, np.float64) / limit, 0.0, 1.0)[:, None]
    return (1 - t) * np.array([1.0, 1.0, 1.0]) + t * np.array([0.85, 0.1, 0.05])


def stretch_picture(body_model: BodyModel, layers: list[DressedLayer], riggers: dict, target_lambda: float = 1.0,
                    resolution: int = 384, limit: float = 0.3):
    """A PIL image: per rigger of ``riggers`` (``{label: Rigger}``), one row of the ``layers`` (one dressed body)
    re-posed to ``target_lambda`` on their own shape, front and back, each vertex coloured by its largest edge
    change (:func:`stretch_colors`, red at ``limit``), with the row's label and its p99 edge change."""
    from PIL import Image, ImageDraw

    from bagdata.render import RenderMesh, RigRenderer
    from bagtrain.dress.outputs import BODY_COLOR, turntable

    body = layers[0].body
    target = BodyParams(body.model, body.shape, float(target_lambda))
    faces_body = body_model.skin_faces.detach().cpu().numpy()
    rows = []
    renderer = RigRenderer(int(resolution), shading="lambert")
    try:
        for label, rigger in riggers.items():
            rig = rigger(body_model, body, [(la.name, la.vertices, la.faces) for la in layers], repose=target)
            meshes = [RenderMesh(rig.reposed_body_vertices, faces_body, BODY_COLOR)]
            p99 = []
            for la, moved in zip(layers, rig.reposed_vertices):
                colors = stretch_colors(vertex_stretch(la.vertices, moved, la.faces), limit)
                meshes.append(RenderMesh(moved, la.faces, (1.0, 1.0, 1.0), colors))
                p99.append(edge_change_p99(la.vertices, moved, la.faces))
            rows.append((f"{label}: p99 edge change {100 * max(p99):.1f} %", np.asarray(turntable(renderer, meshes, 2))))
    finally:
        renderer.close()
    ink = np.argwhere(np.concatenate([r for _, r in rows]).min(-1).reshape(len(rows), *rows[0][1].shape[:2])
                      .min(0) < 250)  # the union of what the rows show
    (y0, x0), (y1, x1) = np.maximum(ink.min(0) - 24, 0), ink.max(0) + 8
    out = Image.new("RGB", (int(x1 - x0), int(y1 - y0) * len(rows)), (255, 255, 255))
    for i, (text, r) in enumerate(rows):
        out.paste(Image.fromarray(r[y0:y1, x0:x1]), (0, i * int(y1 - y0)))
        ImageDraw.Draw(out).text((8, i * int(y1 - y0) + 6), text, fill=(0, 0, 0))
    return out
