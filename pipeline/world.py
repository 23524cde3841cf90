"""World-space error: how far a vertex of the file's own geometry moves (issue 13).

:func:`load_rig` reads what a player needs to pose the file: the node/joint hierarchy, each
joint's rest transform and animated translation/scale, the rotation channels (rotclean's own
readers) and the geometry each joint moves:

* glTF: nodes (``matrix`` or TRS), ``translation``/``scale`` samplers of every animation,
  rigid meshes under a node and skinned meshes through ``JOINTS_n``/``WEIGHTS_n`` with the
  skin's inverse bind matrices (read with rotclean's accessor reader: trimesh's glTF loader
  does not keep joints, weights or skins, nor which primitive a geometry came from). Each
  animation is a clip, evaluated on its own with the other nodes at rest.
* USD: UsdSkel skeletons (topology, rest and bind transforms), the SkelAnimation's
  translations/rotations/scales and the skinned meshes of each binding
  (``UsdSkel.SkinningQuery``: joint influences, joint order, geomBindTransform); points are
  posed in the skeleton's world frame.

:func:`evaluate` poses every joint at every input key time and interval midpoint of a clip
(ancestors' rotations and translations through the hierarchy), skins the vertices (linear
blend skinning) and :func:`displacement` gives the largest distance per vertex between two
playbacks. :func:`compare` is ``rotclean compare A B``; :func:`reduce_world` the length
tolerance of ``--reduce 0.5mm`` (allocation, reduction, verify, repair).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .core.euler import quat_from_euler
from .core.quat import normalize
from .core.reduce_slerp import bisect_reach
from .core.sampling import sample_cubicspline, sample_slerp, sample_step
from .core.skin import (angle_budgets, chain_depth, descendants_mask, quat_to_matrix,
                        trs_matrices, world_matrices)
from .errors import InputError, UnsupportedError, context
from .lengths import format_length, to_scene_units
from .model import CUBICSPLINE, LINEAR, STEP, RotationChannel

__all__ = ["Rig", "Part", "Clip", "NoGeometryError", "load_rig", "channel_quats", "probe_times",
           "evaluate", "displacement", "compare", "reduce_world", "shell_radii"]


class NoGeometryError(InputError):
    """The file has no geometry to measure a length tolerance on."""


@dataclass
class Part:
    """Vertices moved by ``joints`` (rig indices): ``p`` (V, 3) in bind space, ``jidx``
    (V, K) into ``joints``, ``weights`` (V, K); skin matrix of a joint = world @ ``ibm``."""
    name: str
    joints: np.ndarray
    ibm: np.ndarray
    points: np.ndarray
    jidx: np.ndarray
    weights: np.ndarray


@dataclass
class Track:
    times: np.ndarray
    values: np.ndarray            # (N, 3)
    interpolation: str = LINEAR
    in_tangents: np.ndarray | None = None
    out_tangents: np.ndarray | None = None

    def at(self, t):
        if self.times.shape[0] == 1:
            return np.repeat(self.values[:1], t.shape[0], axis=0)
        if self.interpolation == STEP:
            return sample_step(self.times, self.values, t)
        if self.interpolation == CUBICSPLINE:
            return sample_cubicspline(self.times, self.in_tangents, self.values,
                                      self.out_tangents, t, normalize_result=False)
        tc = np.clip(t, self.times[0], self.times[-1])
        return np.stack([np.interp(tc, self.times, self.values[:, k])
                         for k in range(self.values.shape[1])], axis=-1)


@dataclass
class Clip:
    name: str
    rotations: dict = field(default_factory=dict)   # rig joint -> channel key
    tracks: dict = field(default_factory=dict)      # (rig joint, "translation"/"scale") -> Track
    times: list = field(default_factory=list)       # more key times (USD xform op samples)


@dataclass
class Rig:
    path: Path | None
    format: str
    names: list                   # display name per joint/node
    parents: np.ndarray           # (J,) parents first
    rest_t: np.ndarray            # (J, 3)
    rest_q: np.ndarray            # (J, 4)
    rest_s: np.ndarray            # (J, 3)
    static: dict                  # joint -> (4, 4) local matrix that is never animated
    parts: list
    clips: list
    channels: dict                # channel key -> RotationChannel (as read)
    meters_per_unit: float = 1.0
    root: np.ndarray = field(default_factory=lambda: np.eye(4))  # world of the rig's space
    #: clip -> input playback (vertices, joint origins) at clip_times, filled on first use
    cache: dict = field(default_factory=dict, repr=False)
    #: joint -> fn(times, channels) -> (T, 4, 4) local matrices (USD xform op stacks)
    dynamic: dict = field(default_factory=dict, repr=False)
    #: the open document the ``dynamic`` functions read (kept alive with the rig)
    native: object = field(default=None, repr=False)

    @property
    def num_joints(self) -> int:
        return int(self.parents.shape[0])

    @property
    def num_points(self) -> int:
        return sum(p.points.shape[0] for p in self.parts)

    def joint_of(self, key) -> tuple[int, int]:
        """(clip index, joint) of a rotation channel key."""
        for c, clip in enumerate(self.clips):
            for j, k in clip.rotations.items():
                if k == key:
                    return c, j
        raise KeyError(key)


# ============================================================================ playback

def channel_quats(ch: RotationChannel, t) -> np.ndarray:
    """Unit quaternions (M, 4) a player shows for ``ch`` at times ``t`` (clamped ends)."""
    t = np.asarray(t, dtype=np.float64)
    if ch.num_keys == 1:
        v = ch.values[:1]
        q = v if ch.is_quat else quat_from_euler(v, ch.order)
        return np.repeat(normalize(q), t.shape[0], axis=0)
    if ch.is_quat:
        if ch.interpolation == STEP:
            return normalize(sample_step(ch.times, ch.values, t))
        if ch.interpolation == CUBICSPLINE:
            return sample_cubicspline(ch.times, ch.in_tangents, ch.values, ch.out_tangents, t)
        return sample_slerp(ch.times, ch.values, t)
    if ch.interpolation == STEP:
        e = sample_step(ch.times, ch.values, t)
    else:
        tc = np.clip(t, ch.times[0], ch.times[-1])
        e = np.stack([np.interp(tc, ch.times, ch.values[:, k])
                      for k in range(ch.values.shape[1])], axis=-1)
    return quat_from_euler(e, ch.order)


def channel_matrices(ch: RotationChannel, t) -> np.ndarray:
    """(M, 4, 4) column-vector matrices a USD player shows for a ``matrix`` channel (values
    (N, 16) row-major, row-vector convention): component-wise linear (or held) values."""
    t = np.asarray(t, dtype=np.float64)
    if ch.num_keys == 1 or ch.interpolation == STEP:
        v = sample_step(ch.times, ch.values, t)
    else:
        tc = np.clip(t, ch.times[0], ch.times[-1])
        v = np.stack([np.interp(tc, ch.times, ch.values[:, k]) for k in range(16)], axis=-1)
    return np.swapaxes(v.reshape(-1, 4, 4), 1, 2)


def probe_times(times) -> np.ndarray:
    """Every key time and every interval midpoint of the sorted union ``times``."""
    t = np.unique(np.asarray(times, dtype=np.float64))
    if t.shape[0] < 2:
        return t
    return np.sort(np.concatenate([t, 0.5 * (t[:-1] + t[1:])]))


def clip_times(rig: Rig, c: int) -> np.ndarray:
    clip = rig.clips[c]
    ts = [rig.channels[k].times for k in clip.rotations.values()]
    ts += [tr.times for tr in clip.tracks.values()]
    ts += list(clip.times)
    return probe_times(np.concatenate(ts)) if ts else np.zeros(1)


def local_matrices(rig: Rig, c: int, t, channels: dict | None = None) -> np.ndarray:
    """(J, T, 4, 4) local matrices of clip ``c`` at ``t``; ``channels`` (key -> channel)
    replace the rig's own rotation channels."""
    n = t.shape[0]
    J = rig.num_joints
    T = np.repeat(rig.rest_t[:, None], n, axis=1)
    Q = np.repeat(rig.rest_q[:, None], n, axis=1)
    S = np.repeat(rig.rest_s[:, None], n, axis=1)
    clip = rig.clips[c]
    for j, key in clip.rotations.items():
        if j in rig.dynamic:                    # USD op stacks play their channel themselves
            continue
        ch = (channels or {}).get(key, rig.channels[key])
        Q[j] = channel_quats(ch, t)
    for (j, what), tr in clip.tracks.items():
        (T if what == "translation" else S)[j] = tr.at(t)
    m = trs_matrices(T, Q, S)
    for j, mat in rig.static.items():
        m[j] = mat
    for j, fn in rig.dynamic.items():
        m[j] = fn(t, channels or {})
    assert m.shape == (J, n, 4, 4)
    return m


def evaluate(rig: Rig, c: int, t, channels: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Posed points of clip ``c`` at times ``t``: ``(vertices (T, V, 3), joint origins
    (T, J, 3))`` in the rig's world frame (scene units)."""
    world = world_matrices(rig.parents, local_matrices(rig, c, t, channels))
    world = rig.root @ world
    out = []
    for part in rig.parts:
        skin = world[part.joints] @ part.ibm[:, None]          # (P, T, 4, 4)
        out.append(_skin(skin, part))
    verts = np.concatenate(out, axis=1) if out else np.zeros((t.shape[0], 0, 3))
    return verts, np.swapaxes(world[:, :, :3, 3], 0, 1)


def _skin(skin, part: Part) -> np.ndarray:
    """LBS, one pass per joint of the part (vectorized over its vertices and the times)."""
    nt = skin.shape[1]
    out = np.zeros((nt, part.points.shape[0], 3))
    for j, used, w, pts in _influences(part):
        m = skin[j]
        q = np.matmul(m[:, :3, :3], pts)                          # (T, 3, V')
        q += m[:, :3, 3:]
        out[:, used] += np.swapaxes(q, 1, 2) * w[None, :, None]
    return out


def _influences(part: Part) -> list:
    """Per joint of ``part``: (joint, vertex indices, their total weight, points (3, V'))
    of the vertices it influences, computed once per part."""
    cached = part.__dict__.get("_influences")
    if cached is None:
        cached = []
        for j in np.unique(part.jidx[part.weights != 0]):
            w = np.where(part.jidx == j, part.weights, 0.0).sum(axis=1)
            used = np.nonzero(w)[0]
            if used.size:
                cached.append((int(j), used, w[used],
                               np.ascontiguousarray(part.points[used].T)))
        part.__dict__["_influences"] = cached
    return cached


def displacement(a, b) -> np.ndarray:
    """(T, V) distances between two posed point sets (T, V, 3)."""
    d = np.asarray(a) - np.asarray(b)
    return np.sqrt(np.einsum("tvk,tvk->tv", d, d))


# ============================================================================ shells

def carried(rig: Rig, owners: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    key = ("carried", owners)
    if key not in rig.cache:
        rig.cache[key] = _carried(rig, owners)
    return rig.cache[key]


def _carried(rig: Rig, owners: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(direct (J, V), below (J, V), joints_below (J, J))`` bool: the vertices each joint
    moves itself (influence > 0), the vertices it or any joint below it moves, and the
    joints strictly below it. With ``owners`` a vertex influenced by a node without a
    rotation channel counts as moved directly by its nearest animated ancestor (a rigid mesh
    on a child node of an animated joint is that joint's geometry)."""
    desc = descendants_mask(rig.parents)
    J = rig.num_joints
    owner = np.arange(J)
    if owners:
        animated = np.zeros(J, dtype=bool)
        for clip in rig.clips:
            animated[list(clip.rotations)] = True
        for j in range(J):
            p = rig.parents[j]
            if not animated[j] and p >= 0:
                owner[j] = owner[p]
    cols = []
    for part in rig.parts:
        m = np.zeros((J, part.points.shape[0]), dtype=bool)
        for k in range(part.jidx.shape[1]):
            use = part.weights[:, k] > 0
            np.logical_or.at(m, (owner[part.joints[part.jidx[use, k]]], np.nonzero(use)[0]),
                             True)
        cols.append(m)
    direct = np.concatenate(cols, axis=1) if cols else np.zeros((J, 0), dtype=bool)
    below = (desc.astype(np.int64) @ direct.astype(np.int64)) > 0
    strict = desc & ~np.eye(J, dtype=bool)
    return direct, below, strict


def shell_radii(rig: Rig) -> dict:
    """Per joint over every clip's input playback: ``shell`` (J,) the largest distance of the
    vertices it moves from the joint (no vertices: of its farthest descendant joint) and
    ``reach`` (J,) the largest distance of any point moved by it or below it (vertices and
    descendant joints), in scene units."""
    if rig.num_points == 0:
        raise NoGeometryError("has no mesh geometry to measure a length on (a length "
                              "tolerance needs the vertices each joint moves); give an "
                              "angle such as 0.05deg", path=rig.path)
    direct, below, strict = carried(rig, owners=True)
    J = rig.num_joints
    shell = np.zeros(J)
    reach = np.zeros(J)
    far_joint = np.zeros(J)
    for c in range(len(rig.clips) or 1):
        t = clip_times(rig, c) if rig.clips else np.zeros(1)
        if not rig.clips:
            v, o = _rest(rig)
        else:
            if c not in rig.cache:
                rig.cache[c] = evaluate(rig, c, t)
            v, o = rig.cache[c]
        for a in range(J):
            shell[a] = max(shell[a], _farthest(v, direct[a], o[:, a]))
            fj = _farthest(o, strict[a], o[:, a])
            far_joint[a] = max(far_joint[a], fj)
            reach[a] = max(reach[a], _farthest(v, below[a], o[:, a]), fj)
    shell = np.where(direct.any(axis=1), shell, far_joint)
    return {"shell": shell, "reach": reach}


def _farthest(pts, mask, origin) -> float:
    """Largest distance over times of the points ``pts[:, mask]`` (T, V', 3) from
    ``origin`` (T, 3); 0 for no points."""
    if not mask.any():
        return 0.0
    d = pts[:, mask] - origin[:, None]
    return float(np.sqrt((d * d).sum(axis=2).max()))


def _rest(rig):
    rig2 = Rig(**{**rig.__dict__, "clips": [Clip("rest")], "cache": {}})
    return evaluate(rig2, 0, np.zeros(1))


# ============================================================================ loading

def load_rig(path, asset=None) -> Rig:
    """The :class:`Rig` of a glTF or USD file (``asset``: the file's Asset if already read)."""
    from . import api
    path = Path(path)
    if asset is None:
        asset = api.read(path)
    with context(path=path):
        if asset.format == "gltf":
            return _gltf_rig(path, asset)
        if asset.format == "usd":
            return _usd_rig(path, asset)
    raise UnsupportedError(f"world-space evaluation is not available for {asset.format}",
                           path=path)


def _topo(parents_by_node: dict, n: int) -> list:
    order, seen = [], set()
    children: dict = {}
    for c, p in parents_by_node.items():
        children.setdefault(p, []).append(c)
    stack = sorted(children.get(-1, []), reverse=True)
    while stack:
        j = stack.pop()
        if j in seen:
            continue
        seen.add(j)
        order.append(j)
        stack.extend(sorted(children.get(j, []), reverse=True))
    return order


def _gltf_rig(path, asset) -> Rig:
    from .io.gltf import binary as gb
    doc, buffers = asset.doc, asset.buffers
    nodes = doc.get("nodes") or []
    parent = {i: -1 for i in range(len(nodes))}
    for i, nd in enumerate(nodes):
        for ch in nd.get("children") or []:
            parent[ch] = i
    order = _topo(parent, len(nodes))
    if len(order) != len(nodes):
        raise InputError("the node hierarchy has a cycle", path=path)
    idx = {n: k for k, n in enumerate(order)}
    J = len(order)
    parents = np.array([idx[parent[n]] if parent[n] >= 0 else -1 for n in order], dtype=np.int64)
    rest_t, rest_q, rest_s = np.zeros((J, 3)), np.tile([0, 0, 0, 1.0], (J, 1)), np.ones((J, 3))
    static = {}
    for n in order:
        nd, k = nodes[n], idx[n]
        if "matrix" in nd:
            static[k] = np.array(nd["matrix"], dtype=np.float64).reshape(4, 4).T
        rest_t[k] = nd.get("translation", [0, 0, 0])
        rest_q[k] = nd.get("rotation", [0, 0, 0, 1])
        rest_s[k] = nd.get("scale", [1, 1, 1])
    names = [nodes[n].get("name") or f"node {n}" for n in order]

    def acc(i, what):
        raw, a = gb.read_accessor(doc, buffers, i, path, what)
        return gb.decode(raw, a["componentType"], a.get("normalized", False)), a

    parts = []
    skins = doc.get("skins") or []
    for n in order:
        nd = nodes[n]
        if "mesh" not in nd:
            continue
        mesh = (doc.get("meshes") or [])[nd["mesh"]]
        skin = skins[nd["skin"]] if "skin" in nd else None
        if skin is not None:
            joints = np.array([idx[j] for j in skin["joints"]], dtype=np.int64)
            if "inverseBindMatrices" in skin:
                m, _ = acc(skin["inverseBindMatrices"], f"skins[{nd['skin']}].inverseBindMatrices")
                ibm = m.reshape(-1, 4, 4).transpose(0, 2, 1)
            else:
                ibm = np.tile(np.eye(4), (joints.shape[0], 1, 1))
        for p, prim in enumerate(mesh.get("primitives") or []):
            attrs = prim.get("attributes") or {}
            if "POSITION" not in attrs:
                continue
            a = (doc.get("accessors") or [])[attrs["POSITION"]]
            if "bufferView" not in a and "sparse" not in a:
                continue                    # compressed (Draco/meshopt): no plain positions
            pts, _ = acc(attrs["POSITION"], f"meshes[{nd['mesh']}].primitives[{p}].POSITION")
            name = f'meshes[{nd["mesh"]}].primitives[{p}] (nodes[{n}] "{names[idx[n]]}")'
            if skin is None:
                parts.append(Part(name, np.array([idx[n]]), np.eye(4)[None], pts,
                                  np.zeros((pts.shape[0], 1), dtype=np.int64),
                                  np.ones((pts.shape[0], 1))))
                continue
            js, ws = [], []
            s = 0
            while f"JOINTS_{s}" in attrs and f"WEIGHTS_{s}" in attrs:
                jr, _ = gb.read_accessor(doc, buffers, attrs[f"JOINTS_{s}"], path, "JOINTS")
                w, _ = acc(attrs[f"WEIGHTS_{s}"], "WEIGHTS")
                js.append(jr.astype(np.int64))
                ws.append(w)
                s += 1
            if not js:
                continue
            jj, ww = np.concatenate(js, axis=1), np.concatenate(ws, axis=1)
            tot = ww.sum(axis=1, keepdims=True)
            ww = np.where(tot > 0, ww / np.where(tot > 0, tot, 1), 0.0)
            parts.append(Part(name, joints, ibm, pts, jj, ww))

    channels = _as_read(asset)
    clips = []
    for a, anim in enumerate(doc.get("animations") or []):
        clip = Clip(anim.get("name") or f"animations[{a}]")
        samplers = anim.get("samplers") or []
        for c, chd in enumerate(anim.get("channels") or []):
            tgt = chd.get("target") or {}
            if "node" not in tgt:
                continue
            j = idx[tgt["node"]]
            what = tgt.get("path")
            if what == "rotation" and (a, c) in channels:
                clip.rotations[j] = (a, c)
            elif what in ("translation", "scale"):
                smp = samplers[chd["sampler"]]
                t, _ = acc(smp["input"], "input")
                v, _ = acc(smp["output"], "output")
                interp = smp.get("interpolation", LINEAR)
                t = t[:, 0]
                tin = tout = None
                if interp == CUBICSPLINE:
                    v3 = v.reshape(t.shape[0], 3, 3)
                    tin, v, tout = v3[:, 0], v3[:, 1], v3[:, 2]
                clip.tracks[(j, what)] = Track(t, v, interp, tin, tout)
        clips.append(clip)
    return Rig(path, "gltf", names, parents, rest_t, rest_q, rest_s, static, parts, clips,
               channels, 1.0)


def _usd_rig(path, asset) -> Rig:
    from pxr import Gf, Usd, UsdGeom, UsdSkel  # noqa: F401
    stage = asset.native
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    tcps = float(stage.GetTimeCodesPerSecond())
    cache = UsdSkel.Cache()
    roots = [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    channels = _as_read(asset)
    by_attr: dict = {}
    for ch in channels.values():
        by_attr.setdefault(ch.key.attr_path, {})[ch.key.joint] = ch.key
    skel_rot_attrs = set()
    names, parents, static, parts = [], [], {}, []
    rest_t, rest_q, rest_s = [], [], []
    clip = Clip("stage")
    dynamic: dict = {}
    skinned: set = set()
    for r in roots:
        sr = UsdSkel.Root(r)
        cache.Populate(sr, Usd.PrimDefaultPredicate)
        for binding in cache.ComputeSkelBindings(sr, Usd.PrimDefaultPredicate):
            skel = binding.GetSkeleton()
            q = cache.GetSkelQuery(skel)
            topo = q.GetTopology()
            joints = [str(j) for j in q.GetJointOrder()]
            xf = UsdGeom.Xformable(skel.GetPrim())
            w = np.array(xf.ComputeLocalToWorldTransform(Usd.TimeCode.EarliestTime())).T
            sk = len(names)                      # the skeleton's own frame (static world)
            names.append(str(skel.GetPrim().GetPath()))
            parents.append(-1)
            static[sk] = w
            rest_t.append([0, 0, 0]), rest_q.append([0, 0, 0, 1]), rest_s.append([1, 1, 1])
            base = len(names)
            par = [int(topo.GetParent(i)) for i in range(len(joints))]
            if any(p >= i for i, p in enumerate(par)):
                raise UnsupportedError("skeleton joints are not ordered parents first",
                                       path=path)
            rest = list(skel.GetRestTransformsAttr().Get() or [])   # local, parent space
            bind = list(skel.GetBindTransformsAttr().Get() or [])
            for i, jn in enumerate(joints):
                names.append(f"{skel.GetPrim().GetPath()}:{jn}")
                parents.append(base + par[i] if par[i] >= 0 else sk)
                static[base + i] = np.array(rest[i]).T if i < len(rest) else np.eye(4)
                rest_t.append([0, 0, 0]), rest_q.append([0, 0, 0, 1]), rest_s.append([1, 1, 1])
            ibm = np.stack([np.linalg.inv(np.array(b).T) for b in bind]) if bind else \
                np.tile(np.eye(4), (len(joints), 1, 1))
            anim_q = q.GetAnimQuery()
            if anim_q:
                aprim = anim_q.GetPrim()
                anim = UsdSkel.Animation(aprim)
                ajoints = [str(j) for j in (anim.GetJointsAttr().Get() or [])]
                pos = {jn: i for i, jn in enumerate(joints)}
                rattr = str(anim.GetRotationsAttr().GetPath())
                skel_rot_attrs.add(rattr)
                keys = by_attr.get(rattr, {})
                for what, attr in (("translation", anim.GetTranslationsAttr()),
                                   ("scale", anim.GetScalesAttr())):
                    ts = attr.GetTimeSamples()
                    vals = [np.array(attr.Get(tc), dtype=np.float64) for tc in ts] if ts else \
                        [np.array(attr.Get() or [], dtype=np.float64)]
                    tsec = np.array(ts, dtype=np.float64) / tcps if ts else np.zeros(1)
                    for ai, jn in enumerate(ajoints):
                        if jn not in pos or not vals[0].size:
                            continue
                        clip.tracks[(base + pos[jn], what)] = Track(
                            tsec, np.stack([v[ai] for v in vals]), asset_interp(asset))
                for ai, jn in enumerate(ajoints):
                    if jn not in pos:
                        continue
                    k = base + pos[jn]
                    static.pop(k, None)
                    if ai in keys:
                        clip.rotations[k] = keys[ai]
                    else:                              # static rotations: rest from the anim
                        rv = anim.GetRotationsAttr().Get(Usd.TimeCode.EarliestTime())
                        if rv is not None and len(rv) > ai:
                            g = rv[ai]
                            rest_q[k] = [*g.GetImaginary(), g.GetReal()]
                    if (k, "translation") not in clip.tracks or (k, "scale") not in clip.tracks:
                        m = np.array(rest[pos[jn]]).T
                        if (k, "translation") not in clip.tracks:
                            rest_t[k] = m[:3, 3]
                        if (k, "scale") not in clip.tracks:
                            rest_s[k] = np.linalg.norm(m[:3, :3], axis=0)
            for sq in binding.GetSkinningTargets():
                prim = sq.GetPrim()
                skinned.add(prim.GetPath())
                mesh = UsdGeom.PointBased(prim)
                pts = np.array(mesh.GetPointsAttr().Get(Usd.TimeCode.EarliestTime()) or [],
                               dtype=np.float64).reshape(-1, 3)
                if not pts.size:
                    continue
                ji, jw = sq.ComputeVaryingJointInfluences(pts.shape[0])
                K = sq.GetNumInfluencesPerComponent()
                ji = np.array(ji, dtype=np.int64).reshape(-1, K)
                jw = np.array(jw, dtype=np.float64).reshape(-1, K)
                order = sq.GetJointOrder()
                if order:
                    pos = {jn: i for i, jn in enumerate(joints)}
                    remap = np.array([pos[str(jn)] for jn in order], dtype=np.int64)
                    ji = remap[ji]
                gb = np.array(sq.GetGeomBindTransform(Usd.TimeCode.EarliestTime())).T
                pts = pts @ gb[:3, :3].T + gb[:3, 3]
                tot = jw.sum(axis=1, keepdims=True)
                jw = np.where(tot > 0, jw / np.where(tot > 0, tot, 1), 0.0)
                parts.append(Part(str(prim.GetPath()), base + np.arange(len(joints)), ibm, pts,
                                  ji, jw))
    other = {ch.key.attr_path: ch.key for ch in channels.values()
             if ch.key.attr_path not in skel_rot_attrs}
    _usd_xforms(stage, path, other, skinned, tcps, names, parents, static, dynamic,
                         parts, clip)
    for _ in range(len(names) - len(rest_t)):
        rest_t.append([0, 0, 0]), rest_q.append([0, 0, 0, 1]), rest_s.append([1, 1, 1])
    J = len(names)
    rig = Rig(path, "usd", names, np.array(parents, dtype=np.int64),
              np.array(rest_t, dtype=np.float64).reshape(J, 3),
              np.array(rest_q, dtype=np.float64).reshape(J, 4),
              np.array(rest_s, dtype=np.float64).reshape(J, 3), static, parts,
              [clip] if J else [], channels, mpu)
    rig.dynamic = dynamic
    rig.native = stage
    for fn in dynamic.values():
        fn.channels = channels
    return rig


def _usd_xforms(stage, path, rot_keys: dict, skinned: set, tcps: float, names, parents, static,
                dynamic, parts, clip) -> None:
    """Rigid USD geometry: every Xformable prim above a point-based prim that no skeleton
    skins, or holding a rotation channel, becomes a node whose local matrix is the product of
    its xform ops in order (column vectors: ``op0 @ op1 @ ...``); the op a rotation channel
    drives is played from the channel, the others are evaluated by pxr at each time."""
    from pxr import Sdf, Usd, UsdGeom
    want: set = set()
    meshes = []
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if prim.IsA(UsdGeom.PointBased) and prim.GetPath() not in skinned:
            pts = UsdGeom.PointBased(prim).GetPointsAttr().Get(Usd.TimeCode.EarliestTime())
            if pts is not None and len(pts):
                meshes.append((prim, np.array(pts, dtype=np.float64).reshape(-1, 3)))
                want.add(prim.GetPath())
    for ap in rot_keys:
        want.add(Sdf.Path(ap).GetPrimPath())
    chain = set()
    for pth in want:
        p = stage.GetPrimAtPath(pth)
        while p and p.GetPath() != Sdf.Path.absoluteRootPath:
            if p.IsA(UsdGeom.Xformable):
                chain.add(p.GetPath())
            p = p.GetParent()
    index = {}
    for pth in sorted(chain, key=lambda x: (x.pathElementCount, str(x))):
        prim = stage.GetPrimAtPath(pth)
        xf = UsdGeom.Xformable(prim)
        names.append(str(pth))          # placeholder, replaced by the prim's op nodes below
        par = prim.GetParent()
        while par and par.GetPath() not in index and par.GetPath() != Sdf.Path.absoluteRootPath:
            par = par.GetParent()
        reset = xf.GetResetXformStack()
        parent = index[par.GetPath()] if par and par.GetPath() in index and not reset else -1
        ops = xf.GetOrderedXformOps()
        for op in ops:
            if op.GetNumTimeSamples() > 1:
                clip.times.append(np.array(op.GetTimeSamples(), dtype=np.float64) / tcps)
        # one rig node per rotation channel: ops up to and including each driven op, then
        # the rest (a rotation error pivots about the frame of the ops before it)
        cuts = [i for i, op in enumerate(ops) if str(op.GetAttr().GetPath()) in rot_keys]
        bounds = [-1] + cuts + ([len(ops) - 1] if not cuts or cuts[-1] < len(ops) - 1 else [])
        names.pop()
        for s0, s1 in zip(bounds[:-1], bounds[1:]):
            seg = ops[s0 + 1:s1 + 1]
            j = len(names)
            names.append(str(pth) if s1 == bounds[-1] else f"{pth}:{seg[-1].GetOpName()}")
            parents.append(parent)
            parent = j
            ap = str(seg[-1].GetAttr().GetPath()) if seg and s1 in cuts else None
            if ap is not None:
                clip.rotations[j] = rot_keys[ap]
            if ap is None and all(op.GetNumTimeSamples() <= 1 for op in seg):
                m = np.eye(4)
                for op in seg:
                    m = m @ np.array(op.GetOpTransform(Usd.TimeCode.EarliestTime())).T
                static[j] = m
            else:
                dynamic[j] = _op_stack(seg, (ap, rot_keys[ap]) if ap else None, tcps, path)
        index[pth] = len(names) - 1
    for prim, pts in meshes:
        j = index[prim.GetPath()]
        parts.append(Part(str(prim.GetPath()), np.array([j]), np.eye(4)[None], pts,
                          np.zeros((pts.shape[0], 1), dtype=np.int64),
                          np.ones((pts.shape[0], 1))))


def _op_stack(ops, driven, tcps: float, path):
    """fn(times, channels) -> (T, 4, 4): the product of ``ops`` with the driven one played
    from its channel."""
    from pxr import Usd
    ap = driven[0] if driven else None
    key = driven[1] if driven else None
    static_ops = {}
    for i, op in enumerate(ops):
        if str(op.GetAttr().GetPath()) == ap:
            if op.IsInverseOp():
                raise UnsupportedError(f"{ap} is an inverse op; not evaluated", path=path)
        elif op.GetNumTimeSamples() <= 1:
            static_ops[i] = np.array(op.GetOpTransform(Usd.TimeCode.EarliestTime())).T

    def fn(t, channels):
        n = t.shape[0]
        m = np.tile(np.eye(4), (n, 1, 1))
        for i, op in enumerate(ops):
            if str(op.GetAttr().GetPath()) == ap:
                ch = channels.get(key) or fn.channels[key]
                if ch.representation == "matrix":        # xformOp:transform, 16 values
                    r = channel_matrices(ch, t)
                else:
                    r = np.zeros((n, 4, 4))
                    r[:, :3, :3] = quat_to_matrix(channel_quats(ch, t))
                    r[:, 3, 3] = 1.0
            elif i in static_ops:
                r = static_ops[i]
            else:                                 # animated op other than the rotation
                r = np.stack([np.array(op.GetOpTransform(Usd.TimeCode(x * tcps))).T
                              for x in t])
            m = m @ r
        return m
    fn.channels = {}
    return fn


def _as_read(asset) -> dict:
    """key -> channel as read from the file (the reference playback, whatever cleaning has
    put in ``asset.channels`` since)."""
    return {ch.key: asset.original.get(ch.key, ch) for ch in asset.channels}


def asset_interp(asset) -> str:
    ch = asset.channels[0] if asset.channels else None
    return ch.interpolation if ch is not None else LINEAR


# ============================================================================ measuring

def world_errors(rig: Rig, channels: dict, *, base: dict | None = None,
                 other: Rig | None = None) -> dict:
    """Largest vertex displacement between the rig's playback (with ``base`` channels, or as
    read) and the playback with ``channels`` (or of the rig ``other``), per clip:
    ``{"max": float, "per_joint": (J,), "per_point": [(V + J,) per clip], "times": [...]}``."""
    _, below, strict = carried(rig)
    J = rig.num_joints
    per_joint = np.zeros(J)
    overall = 0.0
    per_point, tlist, series = [], [], []
    for c in range(len(rig.clips)):
        t = clip_times(rig, c)
        if base is None:
            if c not in rig.cache:
                rig.cache[c] = evaluate(rig, c, t)
            va, oa = rig.cache[c]
        else:
            va, oa = evaluate(rig, c, t, base)
        vb, ob = evaluate(other if other is not None else rig, c, t,
                          None if other is not None else channels)
        if other is not None and (vb.shape != va.shape or ob.shape != oa.shape):
            raise InputError("the two files do not have the same geometry and joints "
                             f"({va.shape[1]} vs {vb.shape[1]} vertices, {oa.shape[1]} vs "
                             f"{ob.shape[1]} joints)", path=other.path)
        dv, do = displacement(va, vb), displacement(oa, ob)
        mv = dv.max(axis=0) if dv.size else np.zeros(dv.shape[1])
        mo = do.max(axis=0) if do.size else np.zeros(do.shape[1])
        for a in range(J):
            e = max(float(mv[below[a]].max()) if below[a].any() else 0.0,
                    float(mo[strict[a]].max()) if strict[a].any() else 0.0)
            per_joint[a] = max(per_joint[a], e)
        overall = max(overall, float(mv.max()) if mv.size else 0.0,
                      float(mo.max()) if mo.size else 0.0)
        per_point.append(np.concatenate([mv, mo]))
        tlist.append(t)
        series.append(np.maximum(dv.max(axis=1) if dv.size else 0, do.max(axis=1)))
    return {"max": overall, "per_joint": per_joint, "per_point": per_point, "times": tlist,
            "series": series}


def compare(a, b, *, max_length=None) -> dict:
    """Largest vertex displacement between two versions ``a`` and ``b`` of the same asset
    (rotclean compare), posed at every key time and midpoint of ``a``'s clips, overall and
    per rotation channel of ``a``: ``world_error`` is the largest displacement of the
    vertices that channel's joint moves (itself and the joints below it: an ancestor sees its
    descendants' errors), ``caused`` the largest displacement when only that channel is
    taken from ``b`` (0 for a channel that plays the same). Lengths in scene units, ``_m``
    in metres. ``max_length`` (``"1mm"``) adds ``max`` and ``ok``."""
    ra, rb = load_rig(a), load_rig(b)
    shells = shell_radii(ra)
    err = world_errors(ra, {}, other=rb)
    mpu = ra.meters_per_unit
    rows = []
    for c, clip in enumerate(ra.clips):
        t = clip_times(ra, c)
        for j, key in clip.rotations.items():
            ch = ra.channels[key]
            other = rb.channels.get(key)
            caused = 0.0
            if other is None:
                caused = float("nan")
            elif not _plays_same(ch, other, t):
                va, oa = ra.cache[c]
                vb, ob = evaluate(ra, c, t, {key: other})
                caused = max(float(displacement(va, vb).max(initial=0.0)),
                             float(displacement(oa, ob).max(initial=0.0)))
            rows.append({"target": ch.target, "clip": clip.name,
                         "shell_radius": float(shells["shell"][j]),
                         "world_error": float(err["per_joint"][j]),
                         "world_error_m": float(err["per_joint"][j] * mpu),
                         "caused": caused, "caused_m": caused * mpu})
    out = {"a": str(a), "b": str(b), "meters_per_unit": mpu, "world_error": err["max"],
           "world_error_m": err["max"] * mpu, "shown": format_length(err["max"], mpu),
           "vertices": ra.num_points, "joints": ra.num_joints, "channels": rows}
    if max_length is not None:
        lim = to_scene_units(max_length, mpu, "max")
        out["max"] = lim
        out["ok"] = bool(err["max"] <= lim)
    return out


# ============================================================================ reduction

Reducer = Callable[[RotationChannel, float], RotationChannel]


def default_reducer() -> Reducer:
    """Issue 12's angle-bounded reducer (:func:`pipeline.core.reduce.reduce_keys`) as
    ``reducer(channel, radians) -> channel`` keeping a subset of the keys; channels it does
    not reduce (:func:`pipeline.reduce.not_reducible`: matrices, fixed or equal key times)
    keep theirs."""
    from .core.reduce import reduce_keys
    from .reduce import not_reducible

    def run(ch: RotationChannel, tol: float) -> RotationChannel:
        if ch.num_keys < 3 or not_reducible(ch):
            return ch
        r = reduce_keys(ch.times, ch.values, min(float(tol), math.pi),
                        interpolation=ch.interpolation, representation=ch.representation,
                        order=ch.order, in_tangents=ch.in_tangents,
                        out_tangents=ch.out_tangents)
        return subset(ch, np.asarray(r.indices))
    return run


def subset(ch: RotationChannel, k) -> RotationChannel:
    """``ch`` keeping the keys ``k`` (their own values and tangents)."""
    k = np.asarray(k, dtype=np.int64)
    if k.shape[0] == ch.num_keys:
        return ch
    tin = ch.in_tangents[k] if ch.in_tangents is not None else None
    tout = ch.out_tangents[k] if ch.out_tangents is not None else None
    return ch.replace(times=ch.times[k], values=ch.values[k], in_tangents=tin, out_tangents=tout)


def _plays_same(a: RotationChannel, b: RotationChannel, t) -> bool:
    if a.representation == "matrix" or b.representation == "matrix":
        return a.representation == b.representation and np.array_equal(
            channel_matrices(a, t), channel_matrices(b, t))
    return not (_angle(channel_quats(a, t), channel_quats(b, t)) > 0).any()


def _angle(p, q):
    c = np.abs(np.einsum("...k,...k->...", p, q))
    return 2.0 * np.arccos(np.minimum(c, 1.0))


def reduce_world(asset, length, *, reducer: Reducer | None = None, rig: Rig | None = None,
                 start: dict | None = None,
                 max_rounds: int = 12, scale_steps: int = 10,
                 balance_rounds: int = 6) -> tuple[list, dict]:
    """Reduce every rotation channel of ``asset`` so that no vertex of its geometry (nor any
    joint) moves by more than ``length`` (``"0.5mm"``, ``"1cm"``, ``"2u"``) in world space at
    any input key time or interval midpoint.

    1. shells: per joint, the vertices it moves (:func:`shell_radii`);
    2. allocation: angle budget ``L / (depth reach)`` per joint (:func:`core.skin.angle_budgets`);
    3. reduction of each channel with its budget (``reducer(channel, radians)``, issue 12's
       :func:`pipeline.core.reduce.reduce_keys` by default);
    4. verify: the actual poses of input and output, skinned; repair: joints whose points
       exceed ``L`` get their budget scaled by ``0.9 L / error`` and are reduced again;
       after ``max_rounds`` every channel keeps all its keys;
    5. loosen: the first-order bound leaves room on most poses, so all budgets are scaled by
       the largest factor (doubling, then bisection) whose actual poses still meet ``L``;
    6. balance: ``balance_rounds`` rounds move budget from joints whose vertices are near
       ``L`` to those far below it, each verified; the fewest keys within ``L`` are kept.

    ``asset`` is the file as read (its playback is the reference); ``start`` (channel key ->
    channel) are the channels to reduce when they differ from the ones read (cleaned: sign
    fixed, normalized), so ``world_error`` is what clean and reduce introduced together.

    Returns ``(channels, report)``: the new channels in ``asset.channels`` order and a plain
    dict with the bound, the measured largest displacement and per channel ``shell_radius``,
    ``angle_budget_deg``, ``world_error``, ``keys_in``, ``keys_out``."""
    rig = rig or load_rig(asset.path, asset)
    L = to_scene_units(length, rig.meters_per_unit)
    if rig.format == "usd" and any(k.joint is not None for k in rig.channels):
        return _reduce_shared(asset, rig, L, start)      # SkelAnimation: one time axis
    reducer = reducer or default_reducer()
    shells = shell_radii(rig)
    animated = np.zeros(rig.num_joints, dtype=bool)
    owner = {}
    for c, clip in enumerate(rig.clips):
        for j, key in clip.rotations.items():
            animated[j] = True
            owner[key] = j
    depth = chain_depth(rig.parents, animated)
    budget = angle_budgets(L, shells["reach"], depth)
    below = carried(rig)[1]
    strict = carried(rig)[2]
    tol = {k: float(budget[j]) for k, j in owner.items()}
    src = {k: (start or {}).get(k, rig.channels[k]) for k in owner}
    lim = L * (1 + 1e-9)

    def attempt(tols):
        res = _share_times(rig, {k: reducer(src[k], tols[k]) for k in owner}, src)
        return res, world_errors(rig, res)

    out, err = attempt(tol)
    rounds = 0
    while err["max"] > lim and rounds < max_rounds:     # repair: tighten the failing joints
        rounds += 1
        nv = below.shape[1]
        for c, clip in enumerate(rig.clips):
            pp = err["per_point"][c]
            for j, key in clip.rotations.items():
                e = max(float(pp[:nv][below[j]].max()) if below[j].any() else 0.0,
                        float(pp[nv:][strict[j]].max()) if strict[j].any() else 0.0)
                if e > L:
                    tol[key] *= max(0.1, 0.9 * L / e)
        out, err = attempt(tol)
    if err["max"] > lim:                        # give up reducing: every key back
        out = dict(src)
        err = world_errors(rig, out)
        scale = 0.0
    else:
        # the bound is first order and per chain worst case: most poses leave room. Scale
        # every budget by the largest factor the verified poses allow (doubling, then
        # bisection); each candidate is checked on the actual poses, the best kept.
        def keys(o):
            return sum(ch.num_keys for ch in o.values())
        best = (keys(out), 1.0, out, err)
        lo, hi = 1.0, None
        f = 2.0
        for _ in range(scale_steps):
            s_try = f if hi is None else math.sqrt(lo * hi)
            o2, e2 = attempt({k: min(math.pi, v * s_try) for k, v in tol.items()})
            if e2["max"] <= lim:
                lo = s_try
                if keys(o2) < best[0]:
                    best = (keys(o2), s_try, o2, e2)
            else:
                hi = s_try
            if hi is None:
                f *= 2.0
            if hi is not None and hi / lo < 1.05:
                break
        _, scale, out, err = best
        tol = {k: min(math.pi, v * scale) for k, v in tol.items()}
        # balance: joints whose vertices moved well below L get a larger budget, those above
        # a smaller one (factor sqrt(0.95 L / error), within [0.7, 2]); every round is
        # verified on the actual poses and the fewest keys within L are kept
        best_tol = dict(tol)
        cur = dict(tol)
        e_cur = err
        for _ in range(balance_rounds):
            f_j = {}
            for c, clip in enumerate(rig.clips):
                for j, key in clip.rotations.items():
                    e = _subtree_error(e_cur, c, j, below, strict)
                    f_j[key] = 2.0 if e <= 0 else min(2.0, max(0.7, math.sqrt(0.95 * L / e)))
            cur = {k: min(math.pi, v * f_j.get(k, 1.0)) for k, v in cur.items()}
            o2, e_cur = attempt(cur)
            for _ in range(4):                      # back within L: tighten failing joints
                if e_cur["max"] <= lim:
                    break
                for c, clip in enumerate(rig.clips):
                    for j, key in clip.rotations.items():
                        e = _subtree_error(e_cur, c, j, below, strict)
                        if e > L:
                            cur[key] *= max(0.5, 0.95 * L / e)
                o2, e_cur = attempt(cur)
            if e_cur["max"] <= lim and keys(o2) < best[0]:
                best = (keys(o2), scale, o2, e_cur)
                best_tol = dict(cur)
        _, _, out, err = best
        tol = best_tol
    rows = []
    for k, ch in rig.channels.items():
        j = owner.get(k)
        rows.append({"target": ch.target,
                     "shell_radius": float(shells["shell"][j]) if j is not None else None,
                     "angle_budget_deg": math.degrees(tol[k]) if k in tol else None,
                     "world_error": float(err["per_joint"][j]) if j is not None else 0.0,
                     "keys_in": ch.num_keys, "keys_out": out.get(k, ch).num_keys})
    report = {"tolerance": L, "tolerance_m": L * rig.meters_per_unit,
              "meters_per_unit": rig.meters_per_unit, "world_error": err["max"],
              "world_error_m": err["max"] * rig.meters_per_unit, "repair_rounds": rounds,
              "budget_scale": scale,
              "keys_in": sum(r["keys_in"] for r in rows),
              "keys_out": sum(r["keys_out"] for r in rows), "channels": rows}
    return [out.get(ch.key, ch) for ch in asset.channels], report


def _reduce_shared(asset, rig: Rig, L: float, start: dict | None) -> tuple[list, dict]:
    """USD SkelAnimation: all joints of one rotations attribute share one time axis, so the
    kept times are chosen for the whole skeleton at once, in world space directly: greedy
    farthest reach (galloping, then bisection) over the shared key times, a segment being
    feasible when the skinned poses with every joint's kept keys stay within ``L`` of the
    input's at every probe (key time and midpoint) inside it. Several rotation attributes
    (skeletons) share ``L`` equally; the whole result is verified at the end."""
    shells = shell_radii(rig)
    groups: dict = {}
    for k in rig.channels:
        groups.setdefault(k.attr_path, []).append(k)
    src = {k: (start or {}).get(k, rig.channels[k]) for k in rig.channels}
    t_all = clip_times(rig, 0)
    base = rig.cache.get(0) or evaluate(rig, 0, t_all)
    rig.cache[0] = base
    share = L / max(1, len(groups))
    out = dict(src)
    for keys in groups.values():
        times = src[keys[0]].times
        n = times.shape[0]

        def ok(i, j, keys=keys, times=times):
            sel = (t_all >= times[i]) & (t_all <= times[j])
            trial = {k: subset(src[k], [i, j]) for k in keys}
            v, o = evaluate(rig, 0, t_all[sel], {**out, **trial})
            e = max(float(displacement(v, base[0][sel]).max(initial=0.0)),
                    float(displacement(o, base[1][sel]).max(initial=0.0)))
            return e <= share

        kept, i = [0], 0
        while i < n - 1:
            step, good = 1, i + 1
            while good + step < n and ok(i, good + step):
                good += step
                step *= 2
            lo = bisect_reach(ok, i, good, min(good + step, n))
            kept.append(lo)
            i = lo
        for k in keys:
            out[k] = subset(src[k], kept)
    err = world_errors(rig, out)
    if err["max"] > L * (1 + 1e-9):
        out = dict(src)
        err = world_errors(rig, out)
    rows = []
    for c, clip in enumerate(rig.clips):
        for j, k in clip.rotations.items():
            ch = rig.channels[k]
            rows.append({"target": ch.target, "shell_radius": float(shells["shell"][j]),
                         "angle_budget_deg": None, "world_error": float(err["per_joint"][j]),
                         "keys_in": ch.num_keys, "keys_out": out[k].num_keys})
    report = {"tolerance": L, "tolerance_m": L * rig.meters_per_unit,
              "meters_per_unit": rig.meters_per_unit, "world_error": err["max"],
              "world_error_m": err["max"] * rig.meters_per_unit, "repair_rounds": 0,
              "budget_scale": None, "keys_in": sum(r["keys_in"] for r in rows),
              "keys_out": sum(r["keys_out"] for r in rows), "channels": rows}
    return [out.get(ch.key, ch) for ch in asset.channels], report


def _subtree_error(err: dict, c: int, j: int, below, strict) -> float:
    """Largest displacement in clip ``c`` of the points joint ``j`` or a joint below it
    moves (vertices and descendant joints)."""
    pp = err["per_point"][c]
    nv = below.shape[1]
    return max(float(pp[:nv][below[j]].max()) if below[j].any() else 0.0,
               float(pp[nv:][strict[j]].max()) if strict[j].any() else 0.0)


def _share_times(rig: Rig, out: dict, src: dict | None = None) -> dict:
    """USD SkelAnimation joints share one time axis: every joint of one rotations attribute
    keeps the union of the kept times (a superset of each joint's own keys)."""
    if rig.format != "usd":
        return out
    groups: dict = {}
    for k in out:
        groups.setdefault(k.attr_path, []).append(k)
    res = dict(out)
    for keys in groups.values():
        union = np.unique(np.concatenate([out[k].times for k in keys]))
        for k in keys:
            full = (src or rig.channels)[k]
            res[k] = subset(full, np.searchsorted(full.times, union))
    return res


# ============================================================================ plug-in

def reduce_cleaned(asset, report, length, *, reducer: Reducer | None = None) -> dict:
    """``--reduce 0.5mm`` after the fixes: the plug-in for the ``reduce`` option of
    issue 12 when its value is a length (:func:`pipeline.lengths.is_length`).

    ``asset`` holds the cleaned channels (``asset.original`` the ones read: the reference),
    ``report`` the FileReport ``api.clean`` made for them. Reduces ``asset.channels`` in
    place (a subset of each cleaned channel's keys), sets each ChannelReport's ``keys_out``,
    ``shell_radius`` and ``world_error`` (scene units: the largest displacement of the
    vertices the channel's joint moves, clean and reduce together) and returns the world
    report of :func:`reduce_world`."""
    start = {ch.key: ch for ch in asset.channels}
    chans, rep = reduce_world(asset, length, reducer=reducer, start=start)
    asset.channels[:] = chans
    rows = {r["target"]: r for r in rep["channels"]}
    for ch, cr in zip(asset.channels, report.channels):
        r = rows.get(ch.target)
        cr.keys_out = ch.num_keys
        if r is not None:
            cr.shell_radius = r["shell_radius"]
            cr.world_error = r["world_error"]
    report.world = {k: v for k, v in rep.items() if k != "channels"}
    return rep

