"""A minimal, fast GLB writer for the live view: positions, per-vertex colours, indices (normals optional:
viser's client recomputes vertex normals of every GLB mesh it loads, so the live view leaves them out).

trimesh.export builds a whole scene graph per call; the live view only swaps vertex data of a
fixed topology, so this writer packs the arrays straight into a glTF 2.0 binary container. The
index buffer is static per topology and cached by the caller (`GlbWriter`). Colours are written as
COLOR_0 normalised unsigned bytes, which glTF defines as LINEAR: sRGB inputs go through a
256-entry lookup table first (engine.tension.srgb8_to_linear8 semantics).
"""

from __future__ import annotations

import json
import struct
from typing import Optional

import numpy as np

from engine.tension import srgb8_to_linear8

_SRGB_TO_LINEAR = srgb8_to_linear8(np.arange(256, dtype=np.uint8).repeat(3).reshape(256, 3))[:, 0].copy()

ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5121, 5123, 5125


def srgb_to_linear_u8(c: np.ndarray) -> np.ndarray:
    return _SRGB_TO_LINEAR[np.asarray(c, dtype=np.uint8)]


def vertex_normals(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (float32)."""
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    n = len(v)
    idx = faces.reshape(-1)
    out = np.empty((n, 3), dtype=np.float64)
    for k in range(3):
        out[:, k] = np.bincount(idx, weights=np.repeat(fn[:, k], 3), minlength=n)
    ln = np.sqrt((out * out).sum(axis=1))
    ln[ln == 0] = 1.0
    out /= ln[:, None]
    return out.astype(np.float32)


def _pad4(b: bytes, fill: bytes = b"\x00") -> bytes:
    return b + fill * ((4 - len(b) % 4) % 4)


class GlbWriter:
    """Encodes frames of one fixed triangle topology as GLB bytes."""

    def __init__(self, faces: np.ndarray, base_color=(1.0, 1.0, 1.0, 1.0), roughness: float = 0.85):
        faces = np.asarray(faces)
        small = faces.size == 0 or int(faces.max()) < 65535
        self._index_type = UNSIGNED_SHORT if small else UNSIGNED_INT
        self.faces = np.ascontiguousarray(faces, dtype=np.uint16 if small else np.uint32)
        self._index_bytes = _pad4(self.faces.tobytes())
        self.base_color = [float(c) for c in base_color]
        self.roughness = float(roughness)

    def encode(self, positions: np.ndarray, colors_srgb: Optional[np.ndarray] = None,
               normals: Optional[np.ndarray] = None) -> bytes:
        pos = np.ascontiguousarray(positions, dtype=np.float32)
        nv = len(pos)
        chunks: list[bytes] = []
        views, accessors = [], []
        offset = 0

        def add(data: bytes, target: int, comp: int, count: int, typ: str, **extra) -> int:
            nonlocal offset
            views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data), "target": target})
            acc = {"bufferView": len(views) - 1, "componentType": comp, "count": count, "type": typ, **extra}
            accessors.append(acc)
            padded = _pad4(data)
            chunks.append(padded)
            offset += len(padded)
            return len(accessors) - 1

        attrs = {"POSITION": add(pos.tobytes(), ARRAY_BUFFER, FLOAT, nv, "VEC3",
                                 min=pos.min(axis=0).tolist() if nv else [0, 0, 0],
                                 max=pos.max(axis=0).tolist() if nv else [0, 0, 0])}
        if normals is not None:
            nrm = np.ascontiguousarray(normals, dtype=np.float32)
            attrs["NORMAL"] = add(nrm.tobytes(), ARRAY_BUFFER, FLOAT, nv, "VEC3")
        if colors_srgb is not None:
            lin = srgb_to_linear_u8(np.asarray(colors_srgb)[:, :3])
            rgba = np.empty((nv, 4), dtype=np.uint8)  # 4-byte aligned vertex stride
            rgba[:, :3] = lin
            rgba[:, 3] = 255
            attrs["COLOR_0"] = add(rgba.tobytes(), ARRAY_BUFFER, UNSIGNED_BYTE, nv, "VEC4", normalized=True)
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": self.faces.nbytes,
                      "target": ELEMENT_ARRAY_BUFFER})
        accessors.append({"bufferView": len(views) - 1, "componentType": self._index_type,
                          "count": int(self.faces.size), "type": "SCALAR"})
        chunks.append(self._index_bytes)
        offset += len(self._index_bytes)
        doc = {
            "asset": {"version": "2.0", "generator": "seamsim live view"},
            "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "name": "garment"}],
            "meshes": [{"primitives": [{"attributes": attrs, "indices": len(accessors) - 1, "material": 0,
                                        "mode": 4}]}],
            "materials": [{"name": "fabric", "doubleSided": True,
                           "pbrMetallicRoughness": {"baseColorFactor": self.base_color, "metallicFactor": 0.0,
                                                    "roughnessFactor": self.roughness}}],
            "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": offset}],
        }
        js = _pad4(json.dumps(doc, separators=(",", ":")).encode(), b" ")
        binary = b"".join(chunks)
        total = 12 + 8 + len(js) + 8 + len(binary)
        return b"".join([struct.pack("<4sII", b"glTF", 2, total), struct.pack("<I4s", len(js), b"JSON"), js,
                         struct.pack("<I4s", len(binary), b"BIN\x00"), binary])
