"""The garment as a triangle mesh: grid cells plus the band up to the exact outline; GLB/OBJ/PLY.

Topology (static per model, built once, kept on the Model): engine.topology (MeshTopology, mesh_topology);
the welded variant: engine.weld.

Colours: sRGB uint8 per vertex in the Trimesh (trimesh's convention; OBJ and PLY store them as
they are). glTF's COLOR_0 is linear, so export_mesh writes GLB with colours converted by
engine.tension.srgb_to_linear (8-bit, normalised unsigned byte) and adds a double-sided material
(a garment is a sheet: its inside must not be culled).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Optional, Union

import numpy as np
import trimesh

from . import tension
from .topology import (COVER_TOL_M, MIN_AREA_REL, SNAP_TOL_M, MeshTopology, _rest_uv_embedded,  # noqa: F401
                       build_topology, mesh_topology)

FORMATS = (".glb", ".obj", ".ply")

def _vertex_colors(model, topo: MeshTopology, x: np.ndarray, colors) -> Optional[np.ndarray]:
    if colors is None:
        return None
    if isinstance(colors, str):
        if colors != "tension":
            raise ValueError(f"colors must be None, 'tension' or an array, not {colors!r}")
        cp, ce = tension.tension_colors(model, x)
        return topo.values(cp, ce)
    if isinstance(colors, tuple) and len(colors) == 2:
        return topo.values(np.asarray(colors[0]), np.asarray(colors[1]))
    c = np.asarray(colors)
    if c.ndim != 2 or c.shape[1] not in (3, 4):
        raise ValueError(f"colors must be (n, 3) or (n, 4), got shape {c.shape}")
    if len(c) == topo.n_vertices:
        return c
    if len(c) == model.H * model.W:  # per particle: embedded points take their weighted colour
        ce = np.clip(np.rint(tension.embedded_values(model, c.astype(np.float64))), 0, 255).astype(c.dtype)
        return topo.values(c, ce)
    raise ValueError(f"colors has {len(c)} rows: expected {topo.n_vertices} (mesh vertices) or "
                     f"{model.H * model.W} (grid particles)")


EXPORT_MODES = ("welded", "pieces")


def export_topology(model, xe: np.ndarray, export: str = "welded") -> MeshTopology:
    """The topology an export uses: "welded" (every seam closed at embedded positions xe is one
    surface, engine.weld) or "pieces" (one mesh per piece, mesh_topology)."""
    if export not in EXPORT_MODES:
        raise ValueError(f"export must be one of {', '.join(EXPORT_MODES)}, not {export!r}")
    if export == "pieces":
        return mesh_topology(model)
    from .weld import closed_seams, welded_topology
    return welded_topology(model, closed_seams(model, xe))


def garment_mesh(model, x: np.ndarray, xe: np.ndarray, colors=None, export: str = "welded") -> trimesh.Trimesh:
    """The garment's triangle mesh at particle positions x (H*W, 3) and embedded points xe (k, 3).

    colors: None; "tension" (the strain map of engine.tension); an sRGB uint8 array per mesh
    vertex (V, 3|4) or per grid particle (H*W, 3|4) (embedded points then interpolate); or a
    (per_particle, per_embedded) pair. export: "welded" (default: the two sides of every closed
    seam share their vertices, one connected mesh per garment) or "pieces" (separate pieces, the
    static mesh_topology(model) a live view uses).
    """
    topo = export_topology(model, xe, export)
    vc = _vertex_colors(model, topo, x, colors)
    mesh = trimesh.Trimesh(vertices=topo.positions(x, xe), faces=topo.faces, vertex_colors=vc, process=False,
                           validate=False)
    mesh.metadata["name"] = getattr(model, "name", "garment")
    return mesh


def _glb_add_double_sided_material(data: bytes) -> bytes:
    """Give every primitive without a material a double-sided, white, rough one (in-place JSON edit)."""
    magic, version, _ = struct.unpack("<4sII", data[:12])
    if magic != b"glTF":
        return data
    jlen, jtype = struct.unpack("<I4s", data[12:20])
    doc = json.loads(data[20:20 + jlen])
    rest = data[20 + jlen:]
    mats = doc.setdefault("materials", [])
    mat_index = len(mats)
    mats.append({"name": "fabric", "doubleSided": True,
                 "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0,
                                          "roughnessFactor": 0.9}})
    for m in doc.get("meshes", []):
        for prim in m.get("primitives", []):
            prim.setdefault("material", mat_index)
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * ((4 - len(js) % 4) % 4)
    body = struct.pack("<I4s", len(js), jtype) + js + rest
    return struct.pack("<4sII", magic, version, 12 + len(body)) + body


def export_mesh(mesh: trimesh.Trimesh, path: Union[str, Path]) -> Path:
    """Write the mesh as .glb (linear COLOR_0), .obj or .ply (sRGB colours), chosen by suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"cannot export {path.name!r}: unsupported format {suffix or '(no suffix)'!r}; "
                         f"use one of {', '.join(FORMATS)}")
    has_colors = mesh.visual.kind == "vertex"
    if suffix == ".glb":
        out = mesh.copy()
        if has_colors:
            out.visual.vertex_colors = tension.srgb8_to_linear8(np.asarray(mesh.visual.vertex_colors, np.uint8))
        data = out.export(file_type="glb", include_normals=True)
        path.write_bytes(_glb_add_double_sided_material(data))
    elif suffix == ".obj":
        text = mesh.export(file_type="obj", include_color=has_colors, include_normals=True, include_texture=False)
        path.write_text(text if isinstance(text, str) else text.decode("utf-8"))
    else:
        path.write_bytes(mesh.export(file_type="ply", encoding="binary"))
    return path


def read_glb_json(data: bytes) -> tuple[dict, bytes]:
    """(JSON document, binary chunk) of a GLB file's bytes (for checks and tools)."""
    magic, _, total = struct.unpack("<4sII", data[:12])
    if magic != b"glTF":
        raise ValueError("not a GLB file")
    jlen, _ = struct.unpack("<I4s", data[12:20])
    doc = json.loads(data[20:20 + jlen])
    off = 20 + jlen
    binary = b""
    if off + 8 <= len(data):
        blen, _ = struct.unpack("<I4s", data[off:off + 8])
        binary = data[off + 8:off + 8 + blen]
    return doc, binary


def glb_accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """Decode accessor `index` of a GLB (tightly packed or strided buffer views)."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
             5126: np.float32}[acc["componentType"]]
    ncomp = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    itemsize = np.dtype(dtype).itemsize * ncomp
    stride = view.get("byteStride", itemsize)
    n = acc["count"]
    raw = np.frombuffer(binary, dtype=np.uint8, count=stride * (n - 1) + itemsize, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(n, itemsize), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(n, ncomp)
