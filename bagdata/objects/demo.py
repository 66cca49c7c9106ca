"""The demo object collection: meshes that ship inside the ``pyvista`` wheel (a dependency of the
toolkit), written once into a folder as ordinary mesh files; nothing is downloaded.

========================  =====================================================================
file                      from
========================  =====================================================================
``airplane.ply``          ``pyvista/examples/airplane.ply`` as shipped (no colours, Z-up)
``ant.ply``               ``pyvista/examples/ant.ply`` as shipped (no colours)
``nut.ply``               ``pyvista/examples/nut.ply`` as shipped (no colours)
``sphere_colors.ply``     ``pyvista/examples/sphere.ply`` with vertex colours (its normals as RGB)
``globe.glb``             ``pyvista/examples/globe.vtk`` textured with ``2k_earth_daymap.jpg``,
                          turned from its Z-up frame to glTF's Y-up
========================  =====================================================================

pyvista is MIT-licensed; its earth map is from Solar System Scope (https://www.solarsystemscope.com/textures/,
CC BY 4.0, as pyvista's own docs credit it).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from bagdata.io import atomic_path, write_atomic
from bagdata.objects.normalize import up_rotation
from bagdata.objects.sources import FolderSource, ObjectCollection

#: The demo files and the up axis they are read with.
DEMO_FILES = {"airplane.ply": "z", "ant.ply": "y", "nut.ply": "y", "sphere_colors.ply": "y", "globe.glb": "y"}


def pyvista_examples_dir() -> Path:
    """The folder of the example files inside the installed pyvista package."""
    import pyvista.examples

    return Path(pyvista.examples.__file__).parent


def _globe_glb(src: Path) -> bytes:
    """globe.vtk (540 vertices with texture coordinates) + its 2048x1024 earth map -> GLB bytes (Y-up)."""
    import pyvista as pv
    import trimesh
    from PIL import Image

    poly = pv.read(src / "globe.vtk").triangulate()
    faces = np.asarray(poly.faces).reshape(-1, 4)[:, 1:]
    uv = np.asarray(poly.active_texture_coordinates, dtype=np.float64)
    verts = np.asarray(poly.points, dtype=np.float64) @ up_rotation("z").T
    image = Image.open(src / "2k_earth_daymap.jpg").convert("RGB")
    mesh = trimesh.Trimesh(verts, faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, image=image))
    return mesh.export(file_type="glb")


def _sphere_colors(src: Path) -> bytes:
    import trimesh

    mesh = trimesh.load(src / "sphere.ply", process=False)
    rgb = np.round((mesh.vertex_normals * 0.5 + 0.5) * 255).astype(np.uint8)
    colored = trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_colors=np.c_[rgb, np.full(len(rgb), 255, np.uint8)],
                               process=False)
    return colored.export(file_type="ply", encoding="binary")


def write_demo_collection(folder: str | Path) -> Path:
    """Write the demo files into ``folder`` (those present are kept); returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    src = pyvista_examples_dir()
    for name in ("airplane.ply", "ant.ply", "nut.ply"):
        if not (folder / name).is_file():
            with atomic_path(folder / name) as tmp:
                shutil.copyfile(src / name, tmp)
    if not (folder / "sphere_colors.ply").is_file():
        write_atomic(folder / "sphere_colors.ply", _sphere_colors(src))
    if not (folder / "globe.glb").is_file():
        write_atomic(folder / "globe.glb", _globe_glb(src))
    return folder


class DemoSource:
    """The demo collection (:data:`DEMO_FILES`), written into ``folder`` on first use."""

    def __init__(self, folder: str) -> None:
        if not folder:
            raise ValueError("objects.source.folder is not set (where the demo meshes are written)")
        self.folder = Path(os.path.expanduser(str(folder)))

    def collect(self) -> ObjectCollection:
        write_demo_collection(self.folder)
        z_up = tuple(n for n, up in DEMO_FILES.items() if up == "z")
        full = FolderSource(str(self.folder), z_up=z_up).collect()
        return ObjectCollection(tuple(e for e in full.entries if Path(e.path).name in DEMO_FILES), full.skipped)
