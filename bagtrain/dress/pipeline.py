"""The dressing pipeline: image + body -> a body-aligned, penetration-free, rigged wearable.

Stages, each a component from the config (``conf/dress.yaml``) with a frozen result and its
seconds: views (a :class:`~bagtrain.dress.views.ViewSource`) -> matting (a
:class:`~bagtrain.dress.matting.Matting`) -> reconstruction (a :class:`~bagtrain.recon.base.Reconstructor`,
+ Sim(3) fit when the mesh is not aligned) -> one wearable surface -> penetration (all layers, inner to
outer) -> rigging (+ re-pose). Every input is checked before the first heavy stage (:meth:`Dresser.prepare`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from bagdata.body.base import BodyModel, BodyOutput, BodyParams
from bagdata.geometry import as_float64
from bagdata.sdf import BodySDF
from bagtrain.dress.inputs import (
    InputImage,
    check_front_window,
    choose_body,
    load_image,
)
from bagtrain.dress.matting import Mattes, Matting
from bagtrain.dress.openings import PosedSkeleton
from bagtrain.dress.rigging import Rigger, RigResult
from bagtrain.dress.views import OracleViews, Views, ViewSource
from bagtrain.dress.wearable_surface import SurfaceResult, WearableSurface
from bagtrain.fit.sim3 import Sim3Fitter, Sim3Result
from bagtrain.fit.targets import silhouette_iou
from bagtrain.recon.base import ReconMesh, Reconstructor, align_to_views

if TYPE_CHECKING:  # the solver (Warp) loads when the first run needs it
    from bagtrain.penetration import OutfitResult, PenetrationResolver

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class LayerRequest:
    """One layer to dress: its name, its image (None: the oracle sample's) and its views source."""

    name: str
    views: ViewSource
    image: str | InputImage | None = None
    mask: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.views, ViewSource):
            raise ValueError(f"layer {self.name}: its views must come from a ViewSource (views=model, oracle, files "
                             f"or predictions), got {type(self.views).__name__}")


@dataclass(frozen=True, eq=False)
class PreparedLayer:
    """One checked layer: its name, its image and the source of its views."""

    name: str
    image: InputImage
    views: ViewSource


@dataclass(frozen=True, eq=False)
class Prepared:
    """Checked inputs: the body, its posed output and SDF, and per layer the image and views source."""

    body: BodyParams
    body_out: BodyOutput
    sdf: BodySDF
    layers: tuple[PreparedLayer, ...]
    front_overlap: tuple[float, ...]
    seconds: float


@dataclass(frozen=True, eq=False)
class LayerResult:
    """One layer through reconstruction: views, mattes, the aligned mesh, the fit (or None), the
    per-view IoU of the aligned mesh with the mattes, and the wearable surface."""

    name: str
    image: InputImage
    views: Views
    mattes: Mattes
    mesh: ReconMesh
    fit: Sim3Result | None
    view_iou: tuple[float, ...]
    surface: SurfaceResult
    seconds: dict
    colors: np.ndarray | None = None  # (V, 3) of ``mesh``: what the wearable surface was made from
    holes_reopened: bool = False  # the filled holes could not be cleared: the surface was redone with them open


@dataclass(frozen=True, eq=False)
class DressResult:
    """Everything a run made: the prepared inputs, the layers, the solved vertices per layer (same
    faces and colours as the layers' surfaces), the penetration report, surface figures before and
    after per layer, the rig and the seconds per stage."""

    prepared: Prepared
    layers: tuple[LayerResult, ...]
    vertices: tuple[np.ndarray, ...]
    penetration: OutfitResult
    surface_before: tuple[dict, ...]
    surface_after: tuple[dict, ...]
    rig: RigResult | None
    seconds: dict = field(default_factory=dict)


def surface_inside(sdf: BodySDF, vertices: np.ndarray, faces: np.ndarray, samples_per_m2: float) -> dict:
    """How much of a surface lies inside the body (:func:`bagtrain.penetration.surface_figures`):
    ``{"area_inside_fraction", "max_depth" (m), "intersecting_pairs", "num_samples"}``."""
    from bagdata.metrics.penetration import surface_figures

    fig = surface_figures(sdf, vertices, faces, samples_per_m2=samples_per_m2)
    return {"area_inside_fraction": float(fig.area_inside_fraction), "max_depth": float(fig.max_depth),
            "intersecting_pairs": int(fig.intersecting_pairs), "num_samples": int(fig.num_samples)}


class Dresser:
    """Runs the stages (see the module docstring).

    body_model: the body model; matting, reconstructor, fitter, surface, resolver, rigger: the stage
    components (rigger None: no rig, as ``rig=False`` for one call); shape_sampler / pose_sampler: for
    ``body.seed``; window_tolerance: metres the image's mask may lie off the body's front silhouette;
    min_front_overlap: the share of the mask that must lie on it (dilated by the tolerance), else the run
    stops; color: ``{depth_tolerance, sharpness}`` for colouring meshes that come without colours;
    samples_per_m2: density of the surface figures;
    category: the asset category the rig binds with.
    """

    def __init__(self, body_model: BodyModel, matting: Matting, reconstructor: Reconstructor, fitter: Sim3Fitter,
                 surface: WearableSurface, resolver: PenetrationResolver, rigger: Rigger | None = None,
                 shape_sampler=None, pose_sampler=None, window_tolerance: float = 0.05, min_front_overlap: float = 0.4,
                 color: dict | None = None,
                 samples_per_m2: float = 20000.0, category: str = "other"):
        for key, stage, base in (("matting", matting, Matting), ("recon", reconstructor, Reconstructor)):
            if not isinstance(stage, base):
                raise ValueError(f"{key}: {type(stage).__name__} is not a {base.__name__} (conf/{key}/*.yaml)")
        self.body_model = body_model
        self.matting = matting
        self.reconstructor = reconstructor
        self.fitter = fitter
        self.surface = surface
        self.resolver = resolver
        self.rigger = rigger
        self.shape_sampler = shape_sampler
        self.pose_sampler = pose_sampler
        self.window_tolerance = float(window_tolerance)
        if not 0 <= min_front_overlap <= 1:
            raise ValueError(f"min_front_overlap must be in [0, 1], got {min_front_overlap}")
        self.min_front_overlap = float(min_front_overlap)
        self.color = dict(color or {"depth_tolerance": 0.02, "sharpness": 2.0})
        self.samples_per_m2 = float(samples_per_m2)
        self.category = category

    # -- checks before heavy work ------------------------------------------------------------
    def prepare(self, layers: list[LayerRequest], body_params: str | None = None, body_seed: int | None = None
                ) -> Prepared:
        """Check every input (views sources, images, masks, the body) and pose the body."""
        t = time.perf_counter()
        if not layers:
            raise ValueError("nothing to dress: give an image (image=FILE) or oracle views")
        names = [la.name for la in layers]
        if len(set(names)) != len(names):
            raise ValueError(f"layer names must differ, got {names}")
        oracle = None
        for la in layers:
            la.views.check()
            if isinstance(la.views, OracleViews):
                oracle = oracle or la.views.sample()
        self.matting.check()
        body = choose_body(self.body_model, body_params, body_seed, self.shape_sampler, self.pose_sampler,
                           fallback=None if oracle is None else oracle.body)
        import torch

        with torch.no_grad():
            out = self.body_model.forward_params([body])
        verts = as_float64(out.vertices[0])
        faces = out.skin_faces.detach().cpu().numpy()
        images, overlap = [], []
        for la in layers:
            if isinstance(la.image, InputImage):
                img = la.image
            elif la.image is not None:
                img = load_image(la.image, la.mask, self.matting)
            elif isinstance(la.views, OracleViews):
                img = la.views.sample().image
            else:
                raise ValueError(f"layer {la.name}: no image given (image=FILE)")
            overlap.append(check_front_window(img, verts, faces, self.window_tolerance))
            if overlap[-1] < self.min_front_overlap:
                raise ValueError(f"image {img.source}: only {overlap[-1]:.1%} of its mask ({img.alpha_from}) lies "
                                 f"on the body's front silhouette (min_front_overlap={self.min_front_overlap:g}): the "
                                 f"background was not found or the image is not in the rig's front window; pass "
                                 f"mask=FILE or matting=external, or place the wearable with bag-assemble")
            images.append(PreparedLayer(la.name, img, la.views))
        sdf = BodySDF.from_body(out, 0)
        return Prepared(body=body, body_out=out, sdf=sdf, layers=tuple(images), front_overlap=tuple(overlap),
                        seconds=time.perf_counter() - t)

    # -- stages ----------------------------------------------------------------------------------
    def layer(self, layer: PreparedLayer, prepared: Prepared) -> LayerResult:
        """Views -> matting -> reconstruction -> fit -> colours -> wearable surface for one layer."""
        sec = {}
        name, image = layer.name, layer.image
        views = layer.views.generate(image, prepared.body, self.body_model)
        sec["views"] = views.seconds
        log.info("%s: views from %s (%d px) in %.1f s", name, views.source, views.resolution, views.seconds)
        mattes = self.matting(views)
        sec["matting"] = mattes.seconds
        log.info("%s: mattes (%s) in %.1f s", name, ",".join(mattes.methods), mattes.seconds)
        t = time.perf_counter()
        out = prepared.body_out
        body = (as_float64(out.vertices[0]), out.skin_faces.detach().cpu().numpy())
        mesh = self.reconstructor.reconstruct(mattes.rgba, body=body)
        sec["reconstruction"] = time.perf_counter() - t
        log.info("%s: reconstruction %s, %d faces in %.1f s", name, type(self.reconstructor).__name__,
                 len(mesh.faces), sec["reconstruction"])
        t = time.perf_counter()
        mesh, fit = align_to_views(mesh, mattes.rgba, self.fitter)
        iou = fit.view_iou if fit is not None else silhouette_iou(mesh.vertices, mesh.faces, mattes.alpha > 0.5)
        sec["fit"] = time.perf_counter() - t
        log.info("%s: %s, view IoU %s in %.1f s", name, "Sim(3) fit" if fit is not None else "already aligned",
                 np.round(iou, 3).tolist(), sec["fit"])
        colors = mesh.colors
        if colors is None:
            import trimesh

            from bagtrain.recon.visual_hull import vertex_colors

            colors = vertex_colors(trimesh.Trimesh(mesh.vertices, mesh.faces, process=False), mattes.rgba,
                                    self.color["depth_tolerance"], self.color["sharpness"])
        surf = self.surface(mesh.vertices, mesh.faces, colors, prepared.sdf, self.skeleton(prepared))
        sec["surface"] = surf.seconds
        log.info("%s: wearable surface %d faces (dropped %d inside, %d caps, %d islands) in %.1f s", name,
                 len(surf.faces), surf.dropped_inside, surf.dropped_caps, surf.dropped_islands, surf.seconds)
        return LayerResult(name=name, image=image, views=views, mattes=mattes, mesh=mesh, fit=fit,
                           view_iou=tuple(float(x) for x in iou), surface=surf, seconds=sec, colors=colors)

    def skeleton(self, prepared: Prepared) -> PosedSkeleton:
        """The posed skeleton of the prepared body (the wearable surface tells its openings by the bones)."""
        return PosedSkeleton(as_float64(prepared.body_out.joints[0]), tuple(self.body_model.joint_parents),
                             tuple(self.body_model.joint_names))

    def reopened(self, la: LayerResult, prepared: Prepared) -> LayerResult:
        """``la`` with its wearable surface redone leaving the holes open (their patches could not be cleared)."""
        surf = self.surface(la.mesh.vertices, la.mesh.faces, la.colors, prepared.sdf, self.skeleton(prepared),
                            fill_holes=False)
        return replace(la, surface=surf, seconds={**la.seconds, "surface": la.seconds["surface"] + surf.seconds},
                       holes_reopened=True)

    def solve(self, done: list[LayerResult], prepared: Prepared):
        """The penetration solve of the layers' surfaces: (OutfitResult, surface figures before, after)."""
        from bagtrain.penetration import LayerInput

        before = tuple(surface_inside(prepared.sdf, la.surface.vertices, la.surface.faces, self.samples_per_m2)
                       for la in done)
        pen = self.resolver.resolve(prepared.sdf, [LayerInput(la.name, la.surface.vertices, la.surface.faces)
                                                   for la in done])
        after = tuple(surface_inside(prepared.sdf, v, la.surface.faces, self.samples_per_m2)
                      for v, la in zip(pen.vertices, done))
        return pen, before, after

    def __call__(self, layers: list[LayerRequest], body_params: str | None = None, body_seed: int | None = None,
                 repose: BodyParams | None = None, prepared: Prepared | None = None, rig: bool = True) -> DressResult:
        """Every stage for ``layers`` (inner to outer); ``rig=False``: no rigging (the solved asset alone)."""
        prepared = prepared or self.prepare(layers, body_params, body_seed)
        seconds = {"prepare": prepared.seconds}
        done = [self.layer(la, prepared) for la in prepared.layers]
        for la in done:
            for k, v in la.seconds.items():
                seconds[k] = seconds.get(k, 0.0) + v
        t = time.perf_counter()
        pen, before, after = self.solve(done, prepared)
        stuck = [k for k, (la, a) in enumerate(zip(done, after))
                 if a["area_inside_fraction"] > 0 and la.surface.openings is not None
                 and la.surface.openings.holes_filled > 0]
        if stuck:  # a filled hole the solve cannot lift out of the body: no worse than without the fill
            log.warning("%s: the solve left %s of the surface inside the body with its holes filled; redone with "
                        "the holes open", ", ".join(done[k].name for k in stuck),
                        ", ".join(f"{100 * after[k]['area_inside_fraction']:.2f}%" for k in stuck))
            done = [self.reopened(la, prepared) if k in stuck else la for k, la in enumerate(done)]
            pen, before, after = self.solve(done, prepared)
        seconds["penetration"] = time.perf_counter() - t
        for la, b, a in zip(done, before, after):
            log.info("%s: penetration solved, surface inside %.2f%% -> %.2f%% (deepest %.1f -> %.1f mm) in %.1f s",
                     la.name, 100 * b["area_inside_fraction"], 100 * a["area_inside_fraction"], 1000 * b["max_depth"],
                     1000 * a["max_depth"], seconds["penetration"])
        rigged = None
        if rig and self.rigger is not None:
            rigged = self.rigger(self.body_model, prepared.body,
                                 [(la.name, v, la.surface.faces) for la, v in zip(done, pen.vertices)],
                                 self.category, repose)
            seconds["rigging"] = rigged.seconds
            log.info("rigging: skinning weights for %d layers%s in %.1f s", len(done),
                     ", re-posed" if repose is not None else "", rigged.seconds)
        return DressResult(prepared=prepared, layers=tuple(done), vertices=tuple(pen.vertices), penetration=pen,
                           surface_before=before, surface_after=after, rig=rigged, seconds=seconds)
