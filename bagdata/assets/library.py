"""The asset library: every asset of the configured sources, loaded once; broken ones skipped and reported."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bagdata.assets.budget import check_face_count, check_file_size
from bagdata.assets.types import Asset, AssetError

logger = logging.getLogger(__name__)

def resolve_path(path: str | Path) -> Path:
    """Absolute paths as they are (``~`` expanded); relative ones against the working directory, like any CLI path."""
    return Path(path).expanduser().resolve()


@dataclass(frozen=True)
class SkippedAsset:
    """A broken asset left out of the library: the file and the reason."""

    path: str
    reason: str


class AssetLibrary:
    """Assets by id, in a stable order (source, then id). ``skipped`` lists the broken assets."""

    def __init__(self, assets: list[Asset], skipped: list[SkippedAsset] | None = None) -> None:
        self._assets: dict[str, Asset] = {}
        for a in assets:
            if a.id in self._assets:
                raise ValueError(f"duplicate asset id {a.id!r} ({self._assets[a.id].source} and {a.source})")
            self._assets[a.id] = a
        self.skipped: tuple[SkippedAsset, ...] = tuple(skipped or ())

    def __len__(self) -> int:
        return len(self._assets)

    def __iter__(self):
        return iter(self._assets.values())

    def __contains__(self, asset_id: str) -> bool:
        return asset_id in self._assets

    def __getitem__(self, asset_id: str) -> Asset:
        try:
            return self._assets[asset_id]
        except KeyError:
            raise KeyError(f"no asset {asset_id!r}; the library has {len(self)}: {self.ids[:8]}...") from None

    @property
    def ids(self) -> list[str]:
        return list(self._assets)

    def by_category(self, category: str) -> list[Asset]:
        return [a for a in self if a.category == category]

    def merged(self, other: "AssetLibrary") -> "AssetLibrary":
        return AssetLibrary(list(self) + list(other), list(self.skipped) + list(other.skipped))


def _try(loader, path: Path, assets: list, skipped: list, max_faces: int | None = None) -> None:
    """Load one asset file; any failure (and a file over the face budget) is a skip with the file and reason."""
    try:
        check_file_size(path, max_faces)
        asset = loader(path)
        check_face_count(len(asset.faces), max_faces, str(path))
        assets.append(asset)
    except Exception as e:  # noqa: BLE001 - one bad file never stops a build: it is listed, not raised
        reason = str(e) if isinstance(e, AssetError) else f"{path}: {type(e).__name__}: {e}"
        logger.warning("skipping broken asset: %s", reason)
        skipped.append(SkippedAsset(path=str(path), reason=reason))


def load_makehuman_folder(folder: str | Path, base_dm: np.ndarray | None = None,
                          max_faces: int | None = None) -> AssetLibrary:
    """Every ``*.mhclo`` under ``folder`` (its ``clothes/`` and ``hair/`` subfolders, or any layout);
    max_faces: the face budget (:mod:`bagdata.assets.budget`)."""
    from bagdata.assets.makehuman import load_makehuman_asset, read_base_mesh

    folder = resolve_path(folder)
    if not folder.is_dir():
        logger.warning("%s %s does not exist: no assets from it", "MakeHuman asset folder", folder)
        return AssetLibrary([], [SkippedAsset(path=str(folder), reason="MakeHuman asset folder does not exist "
                                              "(the library is the folder base/ of the public "
                                              "makehumancommunity/makehuman-assets repository: pass it as "
                                              "assets.dir=PATH/base)")])
    base = read_base_mesh() if base_dm is None else base_dm
    assets: list[Asset] = []
    skipped: list[SkippedAsset] = []
    for path in sorted(folder.rglob("*.mhclo")):
        kind = "hair" if "hair" in path.relative_to(folder).parts[:-1] else "clothes"
        _try(lambda p: load_makehuman_asset(p, base, kind), path, assets, skipped, max_faces)
    return AssetLibrary(assets, skipped)


def makehuman_entries(folder: str | Path) -> list[str]:
    """Every ``clothes/<name>`` and ``hair/<name>`` subfolder of a MakeHuman ``folder`` holding a ``.mhclo`` file."""
    folder = resolve_path(folder)
    return sorted(f"{kind}/{d.name}" for kind in ("clothes", "hair") if (folder / kind).is_dir()
                  for d in (folder / kind).iterdir() if d.is_dir() and any(d.glob("*.mhclo")))


def load_makehuman_entries(entries, folder: str | Path) -> dict[str, Asset]:
    """``{entry: Asset}`` for MakeHuman folder entries such as ``clothes/shoes01`` (the first ``.mhclo`` of
    each; ``helper/...`` entries, anny's base-mesh shells, are left out). A missing entry raises ValueError."""
    from bagdata.assets.makehuman import load_makehuman_asset, read_base_mesh

    folder = resolve_path(folder)
    base = read_base_mesh()
    out = {}
    for entry in entries:
        if entry.startswith("helper/"):
            continue
        found = sorted((folder / entry).glob("*.mhclo"))
        if not found:
            raise ValueError(f"asset entry {entry!r}: no .mhclo file in {folder / entry}")
        out[entry] = load_makehuman_asset(found[0], base, folder_kind=Path(entry).parts[0])
    return out


def load_generic_folder(folder: str | Path, retargeter=None, max_faces: int | None = None) -> AssetLibrary:
    """Every mesh under ``folder`` with a JSON sidecar (:mod:`bagdata.assets.generic`).

    retargeter: a :class:`bagdata.retarget.Retargeter`; if given, each asset registered to its body
    model is bound on load, so an asset too far from its source body is skipped here. An asset
    registered to another body model is kept unbound: planning a build with it is the error
    (:func:`bagdata.build.plan.catalog_for`), not a skipped asset.
    """
    from bagdata.assets.generic import MESH_SUFFIXES, load_generic_asset

    folder = resolve_path(folder)
    if not folder.is_dir():
        logger.warning("%s %s does not exist: no assets from it", "generic asset folder", folder)
        return AssetLibrary([], [SkippedAsset(path=str(folder), reason="generic asset folder does not exist")])

    def load(p: Path) -> Asset:
        a = load_generic_asset(p)
        check_face_count(len(a.faces), max_faces, str(p))  # before binding, the expensive part
        if retargeter is not None and a.source_model == retargeter.body.name:
            retargeter.bind(a)
        return a

    assets: list[Asset] = []
    skipped: list[SkippedAsset] = []
    for path in sorted(folder.rglob("*")):
        if path.suffix.lower() in MESH_SUFFIXES and path.is_file():
            _try(load, path, assets, skipped, max_faces)
    return AssetLibrary(assets, skipped)


def load_library(makehuman_dir: str | Path | None = None, generic_dir: str | Path | None = None,
                 builtin=None, retargeter=None, body_model=None, max_faces: int | None = 300_000) -> AssetLibrary:
    """Load the configured asset sources into one :class:`AssetLibrary`.

    makehuman_dir: folder of ``.mhclo`` assets (relative paths: against the repository root).
    generic_dir: folder of meshes with JSON sidecars.
    builtin: a :class:`bagdata.assets.builtin.BuiltinGarments` (procedural garments), or None.
    retargeter: a factory ``retargeter(body_model=...) -> Retargeter`` (a Hydra ``_partial_``,
        ``conf/assets/*``'s ``retargeter:``); called with ``body_model``, the selected body model, it
        registers generic assets on load (see :func:`load_generic_folder`). Without both, nothing is
        bound on load.
    max_faces: the face budget (:mod:`bagdata.assets.budget`; None: none): a larger mesh is skipped.
    Broken assets (and a missing folder) are skipped and listed in ``library.skipped``.
    """
    if max_faces is not None and (isinstance(max_faces, bool) or not isinstance(max_faces, int) or max_faces < 1):
        raise ValueError(f"assets.library.max_faces={max_faces!r}: expected an integer >= 1 or null")
    binder = retargeter(body_model=body_model) if retargeter is not None and body_model is not None else None
    lib = AssetLibrary([])
    if builtin is not None:
        lib = lib.merged(AssetLibrary(builtin.build()))
    if makehuman_dir is not None:
        lib = lib.merged(load_makehuman_folder(makehuman_dir, max_faces=max_faces))
    if generic_dir is not None:
        lib = lib.merged(load_generic_folder(generic_dir, binder, max_faces=max_faces))
    logger.info("asset library: %d assets, %d skipped", len(lib), len(lib.skipped))
    return lib
