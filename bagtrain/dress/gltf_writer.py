"""A binary glTF 2.0 (GLB) writer: meshes, nodes, skins, animations, PBR materials and PNG textures.

Written from the glTF 2.0 specification (Khronos): one little-endian binary buffer, a JSON chunk
padded with spaces and a BIN chunk padded with zeros to 4 bytes; every buffer view starts on a
4-byte boundary; vertex attributes get ``target`` 34962 (ARRAY_BUFFER) and indices 34963
(ELEMENT_ARRAY_BUFFER); POSITION accessors and animation inputs carry ``min``/``max``.
Matrices are written column-major, quaternions as ``(x, y, z, w)``.

:class:`GlbBuilder` knows nothing of bodies or garments; :mod:`bagtrain.dress.gltf_skin` builds
the rigged scene with it.
"""

from __future__ import annotations

import json
import struct

import numpy as np

GLB_MAGIC = 0x46546C67  # "glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
TRIANGLES = 4
#: glTF component types: name -> (enum, numpy dtype).
COMPONENTS = {"float": (5126, np.float32), "uint32": (5125, np.uint32), "uint16": (5123, np.uint16),
              "uint8": (5121, np.uint8)}
#: glTF accessor types: name -> components per element.
TYPES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
INTERPOLATIONS = ("LINEAR", "STEP")
PATHS = {"translation": "VEC3", "rotation": "VEC4", "scale": "VEC3", "weights": "SCALAR"}


class GlbBuilder:
    """Collects glTF objects and one binary buffer; :meth:`to_bytes` returns the GLB file.

    generator: the ``asset.generator`` string.
    """

    def __init__(self, generator: str = "BAG toolkit") -> None:
        self._bin = bytearray()
        self.gltf: dict = {"asset": {"version": "2.0", "generator": str(generator)}, "scene": 0,
                           "scenes": [{"nodes": []}], "nodes": [], "meshes": [], "accessors": [],
                           "bufferViews": [], "buffers": []}

    def _append(self, key: str, item: dict) -> int:
        self.gltf.setdefault(key, []).append(item)
        return len(self.gltf[key]) - 1

    def buffer_view(self, data: bytes, target: int | None = None) -> int:
        """A buffer view over ``data`` (appended to the buffer on a 4-byte boundary)."""
        self._bin.extend(b"\0" * (-len(self._bin) % 4))
        view = {"buffer": 0, "byteOffset": len(self._bin), "byteLength": len(data)}
        if target is not None:
            view["target"] = int(target)
        self._bin.extend(data)
        return self._append("bufferViews", view)

    def accessor(self, array: np.ndarray, component: str, kind: str, target: int | None = None,
                 normalized: bool = False, bounds: bool = False) -> int:
        """An accessor over ``array``: ``(N, k)`` (or ``(N,)`` for SCALAR, ``(N, 4, 4)`` for MAT4,
        written column-major) as glTF ``component`` (:data:`COMPONENTS`) of type ``kind`` (:data:`TYPES`)."""
        if component not in COMPONENTS or kind not in TYPES:
            raise ValueError(f"accessor: component {component!r} / type {kind!r} not in {list(COMPONENTS)} / "
                             f"{list(TYPES)}")
        enum, dtype = COMPONENTS[component]
        a = np.asarray(array)
        if kind == "MAT4":
            a = np.swapaxes(a.reshape(-1, 4, 4), 1, 2)  # column-major
        a = np.ascontiguousarray(a.reshape(len(a), -1) if a.ndim > 1 else a.reshape(-1, 1), dtype=dtype)
        if a.shape[1] != TYPES[kind] or len(a) == 0:
            raise ValueError(f"accessor: array of shape {np.shape(array)} does not hold {kind} elements")
        if np.issubdtype(dtype, np.floating) and not np.isfinite(a).all():
            raise ValueError("accessor: array holds non-finite values")
        acc = {"bufferView": self.buffer_view(a.tobytes(), target), "componentType": enum, "count": len(a),
               "type": kind}
        if normalized:
            acc["normalized"] = True
        if bounds:
            acc["min"] = [v.item() for v in a.min(0)]
            acc["max"] = [v.item() for v in a.max(0)]
        return self._append("accessors", acc)

    def node(self, name: str, children: list[int] | None = None, translation=None, rotation=None,
             mesh: int | None = None, skin: int | None = None, root: bool = False) -> int:
        """A node (translation ``(3,)``, rotation quaternion ``(x, y, z, w)``); ``root``: in the scene."""
        n: dict = {"name": str(name)}
        if children:
            n["children"] = [int(c) for c in children]
        if translation is not None:
            n["translation"] = [float(v) for v in translation]
        if rotation is not None:
            n["rotation"] = [float(v) for v in rotation]
        if mesh is not None:
            n["mesh"] = int(mesh)
        if skin is not None:
            n["skin"] = int(skin)
        index = self._append("nodes", n)
        if root:
            self.gltf["scenes"][0]["nodes"].append(index)
        return index

    def mesh(self, name: str, positions: np.ndarray, faces: np.ndarray, material: int | None = None,
             normals: np.ndarray | None = None, colors: np.ndarray | None = None, uv: np.ndarray | None = None,
             joints: np.ndarray | None = None, weights: np.ndarray | None = None,
             color_attribute: str = "COLOR_0", targets: np.ndarray | None = None,
             target_names: list[str] | None = None) -> int:
        """A one-primitive triangle mesh. positions/normals ``(V, 3)``; faces ``(F, 3)`` indices;
        colors ``(V, 3|4)`` in 0..1 (unsigned bytes, as ``color_attribute``: COLOR_0, which viewers
        multiply into the base colour, or an application attribute such as ``_COLOR_0``); uv ``(V, 2)``
        (TEXCOORD_0, v down as glTF has it); joints ``(V, 4)`` skin joint indices and weights ``(V, 4)``
        (JOINTS_0/WEIGHTS_0); targets ``(M, V, 3)`` morph-target position deltas (``mesh.weights`` all 0,
        their names in ``extras.targetNames``)."""
        v = np.asarray(positions, np.float64)
        f = np.asarray(faces, np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"mesh {name!r}: positions (V, 3) and faces (F, 3) expected, got {v.shape}, {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"mesh {name!r}: face indices outside 0..{len(v) - 1}")
        attrs = {"POSITION": self.accessor(v, "float", "VEC3", ARRAY_BUFFER, bounds=True)}
        if normals is not None:
            attrs["NORMAL"] = self.accessor(normals, "float", "VEC3", ARRAY_BUFFER)
        if uv is not None:
            attrs["TEXCOORD_0"] = self.accessor(uv, "float", "VEC2", ARRAY_BUFFER)
        if colors is not None:
            c = np.clip(np.asarray(colors, np.float64), 0, 1)
            if c.shape[1] == 3:
                c = np.concatenate([c, np.ones((len(c), 1))], 1)
            if color_attribute != "COLOR_0" and not color_attribute.startswith("_"):
                raise ValueError(f"mesh {name!r}: colours go to COLOR_0 or an attribute named _NAME, got "
                                 f"{color_attribute!r}")
            attrs[color_attribute] = self.accessor(np.round(c * 255), "uint8", "VEC4", ARRAY_BUFFER, normalized=True)
        if (joints is None) != (weights is None):
            raise ValueError(f"mesh {name!r}: joints and weights come together")
        if joints is not None:
            kind = "uint8" if int(np.max(joints)) < 256 else "uint16"
            attrs["JOINTS_0"] = self.accessor(joints, kind, "VEC4", ARRAY_BUFFER)
            attrs["WEIGHTS_0"] = self.accessor(weights, "float", "VEC4", ARRAY_BUFFER)
        index_kind = "uint16" if len(v) < 65535 else "uint32"
        prim = {"attributes": attrs, "mode": TRIANGLES,
                "indices": self.accessor(f.reshape(-1), index_kind, "SCALAR", ELEMENT_ARRAY_BUFFER)}
        if material is not None:
            prim["material"] = int(material)
        mesh = {"name": str(name), "primitives": [prim]}
        if targets is not None:
            t = np.asarray(targets, np.float64)
            if t.ndim != 3 or t.shape[1:] != v.shape or len(t) == 0 or not np.isfinite(t).all():
                raise ValueError(f"mesh {name!r}: morph targets (M, {len(v)}, 3) finite expected, got {t.shape}")
            prim["targets"] = [{"POSITION": self.accessor(d, "float", "VEC3", ARRAY_BUFFER, bounds=True)} for d in t]
            mesh["weights"] = [0.0] * len(t)
            if target_names is not None:
                if len(target_names) != len(t):
                    raise ValueError(f"mesh {name!r}: {len(t)} morph targets but {len(target_names)} names")
                mesh["extras"] = {"targetNames": [str(n) for n in target_names]}
        return self._append("meshes", mesh)

    def texture(self, png: bytes, name: str = "texture") -> int:
        """A texture from PNG bytes (linear filtering with mipmaps, clamped at the edges)."""
        if not png.startswith(b"\x89PNG\r\n\x1a\n"):
            raise ValueError(f"texture {name!r}: not PNG bytes")
        image = self._append("images", {"name": str(name), "mimeType": "image/png",
                                        "bufferView": self.buffer_view(png)})
        sampler = self._append("samplers", {"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071})
        return self._append("textures", {"name": str(name), "sampler": sampler, "source": image})

    def material(self, name: str, base_color=(1.0, 1.0, 1.0, 1.0), texture: int | None = None,
                 metallic: float = 0.0, roughness: float = 0.8, double_sided: bool = True) -> int:
        """A metallic-roughness PBR material (base colour factor x optional base colour texture)."""
        pbr: dict = {"baseColorFactor": [float(c) for c in base_color], "metallicFactor": float(metallic),
                     "roughnessFactor": float(roughness)}
        if texture is not None:
            pbr["baseColorTexture"] = {"index": int(texture), "texCoord": 0}
        return self._append("materials", {"name": str(name), "pbrMetallicRoughness": pbr,
                                          "doubleSided": bool(double_sided)})

    def skin(self, name: str, joints: list[int], inverse_bind: np.ndarray, skeleton: int) -> int:
        """A skin over joint ``nodes`` with inverse bind matrices ``(J, 4, 4)`` (world -> joint)."""
        ibm = np.asarray(inverse_bind, np.float64)
        if ibm.shape != (len(joints), 4, 4):
            raise ValueError(f"skin {name!r}: {len(joints)} joints but inverse bind matrices of shape {ibm.shape}")
        return self._append("skins", {"name": str(name), "joints": [int(j) for j in joints], "skeleton": int(skeleton),
                                      "inverseBindMatrices": self.accessor(ibm, "float", "MAT4")})

    def animation(self, name: str, channels: list[tuple[int, str, np.ndarray, np.ndarray]],
                  interpolation: str = "LINEAR") -> int:
        """An animation: ``channels`` of ``(node, path, times (K,), values (K, 3|4))``, path one of
        :data:`PATHS` (``weights``: values ``(K, M)``, the node's mesh's M morph weights per key); channels
        with the same times share one input accessor."""
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"animation {name!r}: interpolation {interpolation!r} not in {INTERPOLATIONS}")
        samplers, out, inputs = [], [], {}
        for node, path, times, values in channels:
            if path not in PATHS:
                raise ValueError(f"animation {name!r}: path {path!r} not in {list(PATHS)}")
            t = np.asarray(times, np.float32).reshape(-1)
            if len(t) == 0 or np.any(np.diff(t) <= 0):
                raise ValueError(f"animation {name!r}: times must increase strictly, got {t.tolist()}")
            key = t.tobytes()
            if key not in inputs:
                inputs[key] = self.accessor(t, "float", "SCALAR", bounds=True)
            out_values = np.asarray(values, np.float64)
            if len(out_values) != len(t):
                raise ValueError(f"animation {name!r}: {len(t)} times but {len(out_values)} values on {path}")
            if path == "weights":
                out_values = out_values.reshape(-1, 1)  # K x M scalars, key-major
            samplers.append({"input": inputs[key], "interpolation": interpolation,
                             "output": self.accessor(out_values, "float", PATHS[path])})
            out.append({"sampler": len(samplers) - 1, "target": {"node": int(node), "path": path}})
        return self._append("animations", {"name": str(name), "channels": out, "samplers": samplers})

    def to_bytes(self) -> bytes:
        """The GLB file: header, JSON chunk, BIN chunk."""
        gltf = {k: v for k, v in self.gltf.items() if v != []}
        binary = bytes(self._bin) + b"\0" * (-len(self._bin) % 4)
        gltf["buffers"] = [{"byteLength": len(binary)}]
        text = json.dumps(gltf, separators=(",", ":")).encode()
        text += b" " * (-len(text) % 4)
        total = 12 + 8 + len(text) + 8 + len(binary)
        return b"".join([struct.pack("<III", GLB_MAGIC, 2, total), struct.pack("<II", len(text), CHUNK_JSON), text,
                         struct.pack("<II", len(binary), CHUNK_BIN), binary])
