"""Generator of synthetic glTF 2.0 samples with rotation problems (no dependency but numpy).

    python samples/synth_gltf.py OUT_DIR        # writes the named sample set (see SAMPLES)

Each sample exercises something a real exporter does: dense mocap-like joint chains with runs
of sign-flipped keys, normalized (u)byte/(u)short outputs, sparse output accessors,
CUBICSPLINE with tangents, STEP, accessors shared by several samplers, samplers shared by
several channels, an input shared by rotation and translation, and all three layouts
(``.glb``, ``.gltf`` + ``.bin``, data-URI ``.gltf``). Every file also carries a small mesh,
a material, extras, an unknown extension and names, so writers can be checked for leaving
them alone. Files pass the Khronos glTF-Validator with zero errors.
"""
from __future__ import annotations

import base64
import json
import struct
import sys
from pathlib import Path

import numpy as np

FLOAT, BYTE, UBYTE, SHORT, USHORT, UINT = 5126, 5120, 5121, 5122, 5123, 5125
_DT = {FLOAT: "<f4", BYTE: "<i1", UBYTE: "<u1", SHORT: "<i2", USHORT: "<u2", UINT: "<u4"}
_SCALE = {BYTE: 127.0, UBYTE: 255.0, SHORT: 32767.0, USHORT: 65535.0}
_TYPE = {1: "SCALAR", 3: "VEC3", 4: "VEC4"}


# ----------------------------------------------------------------------------- motion
def smooth_quats(rng, n: int, *, speed: float = 2.0, dt: float = 1 / 30) -> np.ndarray:
    """A smooth random rotation track (n, 4) xyzw, continuous (no flips), float64."""
    w = np.cumsum(rng.normal(0, 1, (n, 3)), axis=0)
    w = w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-9) * speed  # rad/s
    half = 0.5 * w * dt
    ang = np.linalg.norm(half, axis=1, keepdims=True)
    dq = np.concatenate([np.sinc(ang / np.pi) * half, np.cos(ang)], axis=1)
    q = np.empty((n, 4))
    cur = _normalize(rng.normal(size=4))
    # integrate in chunks with a vectorised Hamilton product per step (n is modest here)
    for i in range(n):
        q[i] = cur
        cur = _qmul(cur, dq[i])
    return q


def smooth_quats_fast(rng, n: int, *, turns: float = 20.0) -> np.ndarray:
    """A smooth track by axis-angle interpolation of random waypoints (vectorised, for big n)."""
    m = max(4, int(turns))
    axes = rng.normal(size=(m, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    ang = rng.uniform(-np.pi * 0.9, np.pi * 0.9, m)
    s = np.linspace(0, m - 1, n)
    i = np.minimum(s.astype(np.int64), m - 2)
    f = (s - i)[:, None]
    v = (axes[i] * ang[i, None]) * (1 - f) + (axes[i + 1] * ang[i + 1, None]) * f
    a = np.linalg.norm(v, axis=1, keepdims=True)
    q = np.concatenate([np.sinc(a / (2 * np.pi)) * v * 0.5, np.cos(a / 2)], axis=1)
    q[1:] *= np.where(np.sum(q[1:] * q[:-1], axis=1) < 0, -1.0, 1.0)[:, None]
    # the per-step sign fix above only looks one key back: propagate the cumulative sign
    sgn = np.cumprod(np.where(np.sum(q[1:] * q[:-1], axis=1) < 0, -1.0, 1.0))
    q[1:] *= sgn[:, None]
    return q


def add_flip_runs(rng, q: np.ndarray, *, rate: float = 0.01, max_run: int = 5) -> np.ndarray:
    """Negate runs of keys (about ``rate`` of all keys): the same rotations, flipped signs."""
    q = np.array(q, dtype=np.float64, copy=True)
    n = len(q)
    k = max(1, int(n * rate / ((1 + max_run) / 2)))
    starts = rng.integers(1, max(2, n - 1), k)
    runs = rng.integers(1, max_run + 1, k)
    sign = np.ones(n)
    for s, r in zip(starts, runs):
        sign[s:s + r] = -1.0
    return q * sign[:, None]


def _normalize(q):
    return q / np.linalg.norm(q)


def _qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def quantize(values: np.ndarray, ctype: int) -> np.ndarray:
    if ctype == FLOAT:
        return values.astype("<f4")
    s = _SCALE[ctype]
    lo = -s if ctype in (BYTE, SHORT) else 0
    return np.clip(np.rint(values * s), lo, s).astype(_DT[ctype])


# ----------------------------------------------------------------------------- builder
class Builder:
    """Accumulates a glTF JSON document and one binary buffer (list of aligned pieces)."""

    def __init__(self, name: str):
        self.doc = {"asset": {"version": "2.0", "generator": "rotclean synth_gltf",
                              "extras": {"sample": name}},
                    "extensionsUsed": ["EXT_rotclean_test_unknown"],
                    "extras": {"note": "synthetic rotclean sample", "nested": {"k": [1, 2, 3]}},
                    "scene": 0, "scenes": [{"name": name, "nodes": [0]}], "nodes": [],
                    "accessors": [], "bufferViews": [], "animations": []}
        self.pieces: list = []
        self.length = 0

    def view(self, arr: np.ndarray, *, target: int | None = None, stride: int | None = None) -> int:
        pad = -self.length % 4
        if pad:
            self.pieces.append(bytes(pad))
            self.length += pad
        data = np.ascontiguousarray(arr)
        bv = {"buffer": 0, "byteOffset": self.length, "byteLength": int(data.nbytes)}
        if target is not None:
            bv["target"] = target
        if stride:
            bv["byteStride"] = stride
        self.pieces.append(memoryview(data).cast("B"))
        self.length += data.nbytes
        self.doc["bufferViews"].append(bv)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, arr: np.ndarray, ctype: int = FLOAT, *, normalized=False, minmax=False,
                 view: int | None = None, byte_offset: int = 0, **extra) -> int:
        arr = arr.reshape(len(arr), -1)
        data = arr if arr.dtype == np.dtype(_DT[ctype]) else arr.astype(_DT[ctype])
        acc = {"bufferView": self.view(data) if view is None else view,
               "componentType": ctype, "count": int(len(arr)), "type": _TYPE[arr.shape[1]]}
        if byte_offset:
            acc["byteOffset"] = byte_offset
        if normalized:
            acc["normalized"] = True
        if minmax:
            conv = float if ctype == FLOAT else int
            acc["min"] = [conv(x) for x in data.min(axis=0)]
            acc["max"] = [conv(x) for x in data.max(axis=0)]
        acc.update(extra)
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def sparse_accessor(self, base: np.ndarray, idx: np.ndarray, vals: np.ndarray, ctype: int,
                        *, normalized=False, with_base=True) -> int:
        """An accessor = ``base`` (a view, or zeros when ``with_base`` is False) with
        ``vals`` substituted at ``idx``."""
        acc = {"componentType": ctype, "count": int(len(base)), "type": "VEC4",
               "sparse": {"count": int(len(idx)),
                          "indices": {"bufferView": self.view(idx.astype("<u2")),
                                      "componentType": USHORT},
                          "values": {"bufferView": self.view(quantize(vals, ctype))}}}
        if with_base:
            acc["bufferView"] = self.view(quantize(base, ctype))
        if normalized:
            acc["normalized"] = True
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def node(self, name: str, **kw) -> int:
        self.doc["nodes"].append({"name": name, **kw})
        return len(self.doc["nodes"]) - 1

    def mesh(self, node: int) -> None:
        """A small textured-less box with a material on ``node`` (for 'meshes equal' tests)."""
        p = np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)], "<f4")
        f = np.array([0, 1, 3, 0, 3, 2, 4, 6, 7, 4, 7, 5, 0, 4, 5, 0, 5, 1,
                      2, 3, 7, 2, 7, 6, 0, 2, 6, 0, 6, 4, 1, 5, 7, 1, 7, 3], "<u2")
        pos = self.accessor(p, FLOAT, minmax=True, view=self.view(p, target=34962))
        ind = self.accessor(f, USHORT, view=self.view(f, target=34963))
        self.doc["materials"] = [{"name": "grey", "pbrMetallicRoughness": {
            "baseColorFactor": [0.5, 0.5, 0.5, 1.0]}, "extras": {"keep": True}}]
        self.doc["meshes"] = [{"name": "box", "primitives": [
            {"attributes": {"POSITION": pos}, "indices": ind, "material": 0,
             "extensions": {"EXT_rotclean_test_unknown": {"payload": [1, "two", {"3": 4}]}}}]}]
        self.doc["nodes"][node]["mesh"] = 0

    def animation(self, name: str, samplers: list, channels: list) -> None:
        self.doc["animations"].append({"name": name, "samplers": samplers, "channels": channels,
                                       "extras": {"take": name}})

    def finish(self) -> tuple[dict, list, int]:
        pad = -self.length % 4
        if pad:
            self.pieces.append(bytes(pad))
            self.length += pad
        self.doc["buffers"] = [{"byteLength": self.length}]
        return self.doc, self.pieces, self.length


def save(doc: dict, pieces: list, length: int, path, *, embed: bool = False) -> Path:
    """Write by suffix: ``.glb``; ``.gltf`` + ``<stem>.bin``; ``.gltf`` with a data URI."""
    path = Path(path)
    doc = json.loads(json.dumps(doc))
    if path.suffix == ".glb":
        js = json.dumps(doc, separators=(",", ":")).encode()
        js += b" " * (-len(js) % 4)
        total = 12 + 8 + len(js) + 8 + length
        with open(path, "wb") as f:
            f.write(struct.pack("<4sII", b"glTF", 2, total))
            f.write(struct.pack("<II", len(js), 0x4E4F534A) + js)
            f.write(struct.pack("<II", length, 0x004E4942))
            for p in pieces:
                f.write(p)
        return path
    if embed:
        data = b"".join(bytes(p) for p in pieces)
        doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                    + base64.b64encode(data).decode())
    else:
        doc["buffers"][0]["uri"] = path.stem + ".bin"
        with open(path.with_suffix(".bin"), "wb") as f:
            for p in pieces:
                f.write(p)
    path.write_text(json.dumps(doc, indent=2))
    return path


# ----------------------------------------------------------------------------- samples
def mocap_chain(path, *, joints=12, keys=2000, fps=120.0, rate=0.02, seed=1,
                ctype=FLOAT, fast=False) -> Path:
    """A joint chain, every joint a dense LINEAR rotation track with runs of flipped keys;
    one input accessor shared by all rotations and the root's translation."""
    rng = np.random.default_rng(seed)
    b = Builder(Path(path).stem)
    nodes = []
    for j in range(joints):
        nodes.append(b.node(f"joint{j}", translation=[0.0, 0.25 if j else 0.0, 0.0]))
        if j:
            b.doc["nodes"][nodes[j - 1]]["children"] = [nodes[j]]
    b.mesh(nodes[0])
    t = (np.arange(keys) / fps).astype("<f4")
    tin = b.accessor(t, FLOAT, minmax=True)
    samplers, channels = [], []
    for j in range(joints):
        q = smooth_quats_fast(rng, keys, turns=keys / 60) if fast else smooth_quats(
            rng, keys, dt=1 / fps)
        q = add_flip_runs(rng, q, rate=rate)
        out = b.accessor(quantize(q, ctype), ctype, normalized=ctype != FLOAT)
        samplers.append({"input": tin, "output": out, "interpolation": "LINEAR"})
        channels.append({"sampler": j, "target": {"node": nodes[j], "path": "rotation"}})
    tr = np.stack([np.sin(t), np.zeros_like(t), np.cos(t)], axis=1).astype("<f4")
    samplers.append({"input": tin, "output": b.accessor(tr), "interpolation": "LINEAR"})
    channels.append({"sampler": joints, "target": {"node": nodes[0], "path": "translation"}})
    b.animation("mocap", samplers, channels)
    return save(*b.finish(), path)


def quantized(path, *, keys=240, seed=2, embed=False) -> Path:
    """Normalized BYTE/SHORT outputs with flips, UNSIGNED_BYTE/SHORT (non-negative) outputs."""
    rng = np.random.default_rng(seed)
    b = Builder(Path(path).stem)
    root = b.node("root")
    b.mesh(root)
    t = (np.arange(keys) / 30.0).astype("<f4")
    tin = b.accessor(t, FLOAT, minmax=True)
    samplers, channels = [], []
    for k, ctype in enumerate((SHORT, BYTE, USHORT, UBYTE)):
        n = b.node(f"q{k}")
        b.doc["nodes"][root].setdefault("children", []).append(n)
        q = smooth_quats(rng, keys, speed=1.0)
        if ctype in (USHORT, UBYTE):
            q = np.abs(q)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
        else:
            q = add_flip_runs(rng, q, rate=0.05)
        samplers.append({"input": tin, "output": b.accessor(quantize(q, ctype), ctype,
                                                            normalized=True),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": k, "target": {"node": n, "path": "rotation"}})
    b.animation("quantized", samplers, channels)
    return save(*b.finish(), path, embed=embed)


def sparse(path, *, keys=120, seed=3, embed=True) -> Path:
    """Sparse output accessors: float over a base view, SHORT over a base view; the substituted
    keys are the flipped ones (a common way to patch a track)."""
    rng = np.random.default_rng(seed)
    b = Builder(Path(path).stem)
    root = b.node("root")
    b.mesh(root)
    t = (np.arange(keys) / 24.0).astype("<f4")
    tin = b.accessor(t, FLOAT, minmax=True)
    samplers, channels = [], []
    for k, ctype in enumerate((FLOAT, SHORT)):
        n = b.node(f"s{k}")
        b.doc["nodes"][root].setdefault("children", []).append(n)
        q = smooth_quats(rng, keys, speed=1.5)
        idx = np.sort(rng.choice(np.arange(1, keys), size=keys // 10, replace=False))
        base = q.copy()
        base[idx] = smooth_quats(rng, len(idx))  # garbage under the substituted keys
        out = b.sparse_accessor(base, idx, -q[idx], ctype, normalized=ctype != FLOAT)
        samplers.append({"input": tin, "output": out, "interpolation": "LINEAR"})
        channels.append({"sampler": k, "target": {"node": n, "path": "rotation"}})
    b.animation("sparse", samplers, channels)
    return save(*b.finish(), path, embed=embed)


def cubic(path, *, keys=40, seed=4) -> Path:
    """CUBICSPLINE rotation channels (in-tangent, value, out-tangent per key), some key
    triples negated as a whole (a flip of the key), plus a STEP channel with flips."""
    rng = np.random.default_rng(seed)
    b = Builder(Path(path).stem)
    root = b.node("root")
    b.mesh(root)
    t = np.sort(rng.uniform(0, 4, keys)).astype("<f4")
    t[0] = 0.0
    tin = b.accessor(t, FLOAT, minmax=True)
    samplers, channels = [], []
    for k in range(2):
        n = b.node(f"c{k}")
        b.doc["nodes"][root].setdefault("children", []).append(n)
        q = smooth_quats(rng, keys, speed=2.0, dt=0.1)
        tan = np.gradient(q, t.astype(np.float64), axis=0)
        sign = np.where(rng.random(keys) < 0.2, -1.0, 1.0)
        sign[0] = 1.0
        trip = np.stack([tan, q, tan], axis=1) * sign[:, None, None]
        samplers.append({"input": tin, "output": b.accessor(trip.reshape(-1, 4)),
                         "interpolation": "CUBICSPLINE"})
        channels.append({"sampler": k, "target": {"node": n, "path": "rotation"}})
    n = b.node("stepper")
    b.doc["nodes"][root]["children"].append(n)
    q = add_flip_runs(rng, smooth_quats(rng, keys, speed=3.0), rate=0.2, max_run=2)
    samplers.append({"input": tin, "output": b.accessor(q), "interpolation": "STEP"})
    channels.append({"sampler": 2, "target": {"node": n, "path": "rotation"}})
    b.animation("cubic", samplers, channels)
    return save(*b.finish(), path)


def shared(path, *, keys=60, seed=5) -> Path:
    """Sharing, as InterpolationTest does: one output accessor used by a STEP and a LINEAR
    sampler; the same output with a second (slower) input; one sampler driving two nodes;
    accessors with byteOffset into a shared view."""
    rng = np.random.default_rng(seed)
    b = Builder(Path(path).stem)
    root = b.node("root")
    b.mesh(root)
    kids = [b.node(f"n{k}") for k in range(4)]
    b.doc["nodes"][root]["children"] = kids
    t1 = (np.arange(keys) / 30.0).astype("<f4")
    t2 = (np.arange(keys) / 15.0).astype("<f4")
    q = add_flip_runs(rng, smooth_quats(rng, keys, speed=2.0), rate=0.1)
    # both inputs live in one view, the second at a byteOffset
    v = b.view(np.concatenate([t1, t2]))
    in1 = b.accessor(t1, FLOAT, minmax=True, view=v)
    in2 = b.accessor(t2, FLOAT, minmax=True, view=v, byte_offset=t1.nbytes)
    out = b.accessor(q)
    samplers = [{"input": in1, "output": out, "interpolation": "STEP"},
                {"input": in1, "output": out, "interpolation": "LINEAR"},
                {"input": in2, "output": out, "interpolation": "LINEAR"}]
    channels = [{"sampler": 0, "target": {"node": kids[0], "path": "rotation"}},
                {"sampler": 1, "target": {"node": kids[1], "path": "rotation"}},
                {"sampler": 2, "target": {"node": kids[2], "path": "rotation"}},
                {"sampler": 1, "target": {"node": kids[3], "path": "rotation"}}]
    b.animation("shared", samplers, channels)
    return save(*b.finish(), path)


#: name -> (function, file name)
SAMPLES = {
    "mocap_chain": (mocap_chain, "mocap_chain.glb"),
    "quantized": (quantized, "quantized.gltf"),
    "sparse": (sparse, "sparse.gltf"),
    "cubic": (cubic, "cubic.glb"),
    "shared": (shared, "shared.gltf"),
}


def generate_all(out_dir) -> dict[str, Path]:
    """Write every sample of :data:`SAMPLES` into ``out_dir/<name>/``; returns name -> path."""
    out = {}
    for name, (fn, fname) in SAMPLES.items():
        d = Path(out_dir) / name
        d.mkdir(parents=True, exist_ok=True)
        out[name] = fn(d / fname)
    return out


if __name__ == "__main__":
    for name, p in generate_all(sys.argv[1] if len(sys.argv) > 1 else "samples/gltf/synth").items():
        print(name, p)
