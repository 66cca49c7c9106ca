"""The face budget of asset loading: a mesh larger than ``max_faces`` triangles is skipped (with the
reason in the library's ``skipped`` list and the build manifest) before anything expensive - binding,
retargeting, signed distances - touches it, so one huge file neither stalls nor exhausts a build.

Memory stays bounded too: a file larger than :data:`BYTES_PER_FACE` bytes per budgeted face is
refused before it is parsed (a 300k-face budget admits files up to 150 MB: a binary PLY of 300k faces
is about 10 MB, an OBJ about 25 MB, a GLB with embedded textures rarely more than 100 MB).
"""

from __future__ import annotations

from pathlib import Path

from bagdata.assets.types import AssetError

#: File bytes admitted per face of the budget (before parsing).
BYTES_PER_FACE = 500


def check_file_size(path: str | Path, max_faces: int | None) -> None:
    """``AssetError`` naming ``path`` if the file is too large to parse within the face budget."""
    if max_faces is None:
        return
    size = Path(path).stat().st_size
    if size > max_faces * BYTES_PER_FACE:
        raise AssetError(f"{path}: {size / 1e6:.1f} MB file, over the {max_faces * BYTES_PER_FACE / 1e6:.0f} MB "
                         f"that the face budget max_faces={max_faces} admits; not read")


def check_face_count(num_faces: int, max_faces: int | None, where: str) -> None:
    """``AssetError`` naming ``where`` if a mesh has more triangles than ``max_faces`` (None: no budget)."""
    if max_faces is not None and num_faces > max_faces:
        raise AssetError(f"{where}: {num_faces} faces, over the face budget max_faces={max_faces} "
                         f"(decimate it, or raise assets.library.max_faces)")
