"""World-space tolerances (issue 13): geometry per joint, skinned playback checked against
independent players (three.js for glTF, UsdSkel.BakeSkinning for USD), rotclean compare, and
the length-bounded reduction (allocation down each chain, verify, repair)."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import pipeline
from helpers import ROOT, SHARED_ASSETS
from helpers.cli import run
from helpers.world import baked_points, chain_glb, three_skin, usd_chain
from pipeline import world
from pipeline.core import skin
from pipeline.errors import OptionError
from pipeline.lengths import parse_length, to_scene_units

CESIUMMAN = SHARED_ASSETS / "gltf_cesiumman" / "CesiumMan.glb"
FOX = SHARED_ASSETS / "gltf_fox" / "Fox.glb"
ROBOT = SHARED_ASSETS / "gltf_raylib_robot" / "robot.glb"
BOX = SHARED_ASSETS / "gltf_BoxAnimated" / "BoxAnimated.gltf"
TRUCK = SHARED_ASSETS / "gltf_cesiummilktruck" / "CesiumMilkTruck.glb"
USD_ARM = SHARED_ASSETS / "usd_openusd_skinnedArm" / "skinnedArm.usda"
USD_CESIUM = SHARED_ASSETS / "usdz_usdwg_CesiumMan" / "CesiumMan.usdz"
USD_RIGGED = SHARED_ASSETS / "usdz_usdwg_RiggedSimple" / "RiggedSimple.usdz"


# ----------------------------------------------------------------------------- core math

def test_core_matrices_match_scipy_and_compose_parents_first(rng):
    q = rng.normal(size=(50, 4))
    m = skin.quat_to_matrix(q)
    np.testing.assert_allclose(m, Rotation.from_quat(q).as_matrix(), atol=1e-12)
    t, s = rng.normal(size=(50, 3)), rng.uniform(0.5, 2, (50, 3))
    trs = skin.trs_matrices(t, q, s)
    p = rng.normal(size=3)
    np.testing.assert_allclose(trs[:, :3, :3] @ p + trs[:, :3, 3],
                               Rotation.from_quat(q).apply(p * s) + t, atol=1e-12)
    local = skin.trs_matrices(t[:3, None], q[:3, None], s[:3, None])       # 3 joints, 1 time
    w = skin.world_matrices([-1, 0, 1], local)
    np.testing.assert_allclose(w[2, 0], local[0, 0] @ local[1, 0] @ local[2, 0], atol=1e-12)
    with pytest.raises(ValueError, match="before its child"):
        skin.world_matrices([1, -1], local[:2])


def test_core_chain_depth_and_budget_bound_random_chains(rng):
    parents = np.array([-1, 0, 1, 1, 3, -1, 5])
    animated = np.array([True, True, False, True, True, True, False])
    # chains: 0-1-2 (2 animated), 0-1-3-4 (4), 5-6 (1)
    np.testing.assert_array_equal(skin.chain_depth(parents, animated), [4, 4, 2, 4, 4, 1, 1])
    # the budget bound: random chains, random errors within budget, every point within L
    for _ in range(20):
        n = int(rng.integers(2, 12))
        offs = rng.normal(size=(n, 3)) * rng.uniform(0.05, 1.0)
        local = skin.trs_matrices(offs, rng.normal(size=(n, 4)), np.ones((n, 3)))[:, None]
        par = np.arange(n) - 1
        w = skin.world_matrices(par, local)
        tip = rng.normal(size=(5, 3)) * 0.3                      # points on the last joint
        pts = skin.transform_points(w[-1, 0], tip)
        origins = w[:, 0, :3, 3]
        reach = np.array([max(np.linalg.norm(pts - origins[a], axis=1).max(),
                              np.linalg.norm(origins[a:] - origins[a], axis=1).max())
                          for a in range(n)])
        L = 0.001
        th = skin.angle_budgets(L, reach, skin.chain_depth(par, np.ones(n, dtype=bool)))
        axis = rng.normal(size=(n, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        err = Rotation.from_rotvec(axis * th[:, None]).as_quat()
        bad = local.copy()
        bad[:, 0, :3, :3] = skin.quat_to_matrix(err) @ local[:, 0, :3, :3]
        pb = skin.transform_points(skin.world_matrices(par, bad)[-1, 0], tip)
        assert np.linalg.norm(pb - pts, axis=1).max() <= L * (1 + 1e-9)


def test_lengths_units():
    assert parse_length("0.5mm") == (0.5, "mm")
    assert to_scene_units("1mm", 1.0) == pytest.approx(0.001)
    assert to_scene_units("1mm", 0.01) == pytest.approx(0.1)          # cm scene
    assert to_scene_units("2cm", 0.01) == pytest.approx(2.0)
    assert to_scene_units("3u", 0.01) == 3.0
    for bad in ("0.5deg", "-1mm", "mm", "1 parsec", 0.5):
        with pytest.raises(OptionError, match="length"):
            parse_length(bad)


# ----------------------------------------------------------------------------- geometry

def _part_key(part):
    m = re.match(r"meshes\[(\d+)\]\.primitives\[(\d+)\] \(nodes\[(\d+)\]", part.name)
    return f"{m.group(3)}:{m.group(1)}:{m.group(2)}"


def _check_against_three(path, clips=None, n=4):
    rig = world.load_rig(path)
    clips = range(len(rig.clips)) if clips is None else clips
    sample = {c: world.clip_times(rig, c)[:: max(1, len(world.clip_times(rig, c)) // n)][:n]
              for c in clips}
    out = three_skin(path, path, {}, sample)
    worst, scale = 0.0, 0.0
    for c in clips:
        v, _ = world.evaluate(rig, c, sample[c])
        off = 0
        for part in rig.parts:
            k = part.points.shape[0]
            th = np.array(out[str(c)]["sample"][_part_key(part)]).reshape(len(sample[c]), k, 3)
            worst = max(worst, float(np.abs(th - v[:, off:off + k]).max()))
            scale = max(scale, float(np.abs(v).max()))
            off += k
    return worst, scale


@pytest.mark.parametrize("path", [CESIUMMAN, FOX, BOX, TRUCK], ids=lambda p: p.stem)
def test_gltf_playback_equals_three_js(path):
    """Posed and skinned vertices (rigid and skinned meshes, every clip) equal three.js's
    (SkinnedMesh.applyBoneTransform, matrixWorld) to float32 precision."""
    worst, scale = _check_against_three(path)
    assert worst <= 1e-6 * max(scale, 1.0)


def test_gltf_robot_playback_equals_three_js():
    worst, scale = _check_against_three(ROBOT, clips=[0, 5], n=3)
    assert worst <= 1e-6 * scale


def test_gltf_rest_geometry_equals_trimesh():
    """Rigid meshes at rest are where trimesh's scene graph puts them."""
    import trimesh
    rig = world.load_rig(TRUCK)
    rest = world._rest(rig)[0][0]
    ref = trimesh.load(TRUCK, force="scene", process=False).to_geometry().vertices
    d1, _ = cKDTree(ref).query(rest)
    d2, _ = cKDTree(rest).query(ref)
    assert max(d1.max(), d2.max()) < 1e-6


@pytest.mark.parametrize("path", [USD_ARM, USD_CESIUM, USD_RIGGED], ids=lambda p: p.stem)
def test_usd_skinning_equals_bake_skinning(path):
    rig = world.load_rig(path)
    tcps = float(pipeline.read(path).channels[0].meta["time_codes_per_second"])
    t = world.clip_times(rig, 0)
    t = t[np.isclose(t * tcps, np.round(t * tcps))]         # BakeSkinning bakes whole frames
    v, _ = world.evaluate(rig, 0, t)
    baked = baked_points(path, list(np.round(t * tcps)))
    off = 0
    for part in rig.parts:
        k = part.points.shape[0]
        np.testing.assert_allclose(v[:, off:off + k], baked[part.name],
                                   atol=2e-5 * np.abs(v).max())
        off += k


def test_shell_radii_rigid_chain(tmp_path):
    """Joints above the mesh move no geometry directly: their shell is the distance to the
    farthest descendant joint; the last joint owns the cube on its (unanimated) child."""
    rig = world.load_rig(chain_glb(tmp_path / "c.glb", joints=4, length=0.2, amp=0.0))
    sh = world.shell_radii(rig)
    np.testing.assert_allclose(sh["shell"][:3], [0.6, 0.4, 0.2], atol=1e-6)
    corner = np.linalg.norm([0.06, 0.01, 0.01])
    assert sh["shell"][3] == pytest.approx(corner, abs=1e-6)
    assert sh["reach"][0] == pytest.approx(np.linalg.norm([0.66, 0.01, 0.01]), abs=1e-6)


def test_no_geometry_refuses_a_length(tmp_path):
    p = chain_glb(tmp_path / "bones.glb", mesh=None)
    with pytest.raises(world.NoGeometryError) as e:
        world.reduce_world(pipeline.read(p), "1mm")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(p)) and "no mesh geometry" in msg
    r = run("compare", str(p), str(p))
    assert r.exit_code == 1
    assert r.stderr.strip().splitlines() == [f"rotclean: error: {msg}"]


# ----------------------------------------------------------------------------- compare

def test_compare_cli_gate(tmp_path):
    a = chain_glb(tmp_path / "a.glb", mesh="skinned")
    asset = pipeline.read(a)
    ch = asset.channels[2]
    q = ch.values.copy()
    rot = Rotation.from_rotvec([0, 0, math.radians(1.0)])
    q[10] = (rot * Rotation.from_quat(q[10])).as_quat()      # 1 degree at one key of j2
    asset.channels[2] = ch.replace(values=q)
    b = tmp_path / "b.glb"
    pipeline.write(asset, b)
    rep = world.compare(a, b)
    # j2 sits 0.3 m from the root; the bar reaches 1.35 m: 1 degree moves the far end ~1.8 cm
    assert 0.01 < rep["world_error"] < math.radians(1.0) * 1.1
    rows = [r for r in rep["channels"]]
    # the root sees every vertex; only the changed channel caused anything
    assert rows[0]["world_error"] == pytest.approx(rep["world_error"])
    assert rows[2]["caused"] == pytest.approx(rep["world_error"])
    assert [r["caused"] for i, r in enumerate(rows) if i != 2] == [0.0] * 7
    three = three_skin(a, b, {0: world.clip_times(world.load_rig(a), 0)})
    assert three["0"]["max"] == pytest.approx(rep["world_error"], rel=1e-4)
    ok = run("compare", str(a), str(b), "--max", "5cm", "--json")
    assert ok.exit_code == 0 and json.loads(ok.stdout)["ok"] is True
    bad = run("compare", str(a), str(b), "--max", "1mm")
    assert bad.exit_code == 1 and "more than --max 1mm" in bad.stderr
    assert run("compare", str(a), str(b), "--max", "1deg").exit_code == 2


# ----------------------------------------------------------------------------- reduction

def _single_angle(rig, L):
    """The fewest keys of one angle for every channel within L (bench/world.py: bisection,
    then a scan around it, each verified on the skinned poses)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("bench_world", ROOT / "bench" / "world.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    th, o, e = bench.single_angle(rig, L, steps=12, scan=8)
    assert e["max"] <= L
    return th, sum(c.num_keys for c in o.values())


def test_deep_chain_only_the_hierarchy_bound_holds(tmp_path):
    """Per-joint angles from each joint's own shell (L / shell) overshoot on a deep chain:
    the errors of the ancestors add up. The chain-aware allocation holds before any repair
    or loosening, and after loosening too (checked by three.js)."""
    for mesh in ("rigid", "skinned"):
        p = chain_glb(tmp_path / f"{mesh}.glb", mesh=mesh, keys=120)
        asset = pipeline.read(p)
        rig = world.load_rig(p, asset)
        sh = world.shell_radii(rig)
        L = 0.001
        red = world.default_reducer()
        naive = {k: red(ch, L / sh["shell"][rig.joint_of(k)[1]])
                 for k, ch in rig.channels.items()}
        assert world.world_errors(rig, naive)["max"] > 2 * L
        _, plain = world.reduce_world(asset, "1mm", rig=rig, max_rounds=0, scale_steps=0,
                                      balance_rounds=0)
        assert plain["world_error"] <= L and plain["keys_out"] < plain["keys_in"]
        chans, rep = world.reduce_world(asset, "1mm", rig=rig)
        assert rep["world_error"] <= L and rep["keys_out"] < plain["keys_out"]
        asset.channels = chans
        out = tmp_path / f"{mesh}.out.glb"
        pipeline.write(asset, out)
        three = three_skin(p, out, {0: world.clip_times(rig, 0)})
        assert three["0"]["max"] <= L * (1 + 1e-5)


@pytest.mark.parametrize("path", [CESIUMMAN, FOX], ids=lambda p: p.stem)
def test_gltf_reduce_1mm_three_js_and_fewer_keys_than_one_angle(path, tmp_path):
    asset = pipeline.read(path)
    rig = world.load_rig(path, asset)
    chans, rep = world.reduce_world(asset, "1mm", rig=rig)
    assert rep["world_error"] <= 0.001
    rows = rep["channels"]
    assert all(r["shell_radius"] > 0 and r["world_error"] <= 0.001 for r in rows)
    asset.channels = chans
    out = tmp_path / path.name
    pipeline.write(asset, out)
    probe = {c: world.clip_times(rig, c) for c in range(len(rig.clips))}
    three = three_skin(path, out, probe)
    assert max(v["max"] for v in three.values()) <= 0.001 * (1 + 1e-4)
    assert world.compare(path, out, max_length="1mm")["ok"]
    _, single_keys = _single_angle(rig, 0.001)
    assert rep["keys_out"] < single_keys


def test_usd_reduce_1mm_bake_skinning(tmp_path):
    asset = pipeline.read(USD_RIGGED)
    rig = world.load_rig(USD_RIGGED, asset)
    chans, rep = world.reduce_world(asset, "1mm", rig=rig)
    assert rep["keys_out"] < rep["keys_in"] / 2 and rep["world_error_m"] <= 0.001
    assert len({c.num_keys for c in chans}) == 1           # one time axis for the skeleton
    asset.channels = chans
    out = tmp_path / "RiggedSimple.usdz"
    pipeline.write(asset, out)
    tcps = float(asset.channels[0].meta["time_codes_per_second"])
    codes = list(np.unique(np.round(world.clip_times(rig, 0) * tcps)))
    a, b = baked_points(USD_RIGGED, codes), baked_points(out, codes)
    moved = max(np.linalg.norm(a[k] - b[k], axis=2).max() for k in a) * rig.meters_per_unit
    assert 0 < moved <= 0.001
    assert world.compare(USD_RIGGED, out)["world_error_m"] <= 0.001


@pytest.mark.parametrize("mpu", [0.01, 1.0])
def test_usd_meters_per_unit(tmp_path, mpu):
    """The same rig in metres (0.15 m joints) in a cm scene and a m scene: 1mm is 0.1 units
    in the first, 0.001 in the second; both meet it in metres, and 1 mm given as ``u`` or
    ``m`` keeps the same keys."""
    p = usd_chain(tmp_path / f"c{mpu}.usda", meters_per_unit=mpu, keys=120, length=0.15 / mpu)
    asset = pipeline.read(p)
    rig = world.load_rig(p, asset)
    assert rig.meters_per_unit == mpu
    _, rep = world.reduce_world(asset, "1mm", rig=rig)
    assert rep["tolerance"] == pytest.approx(0.001 / mpu)
    assert rep["world_error_m"] <= 0.001 and rep["world_error"] <= 0.001 / mpu
    assert rep["keys_out"] < rep["keys_in"]               # same size in metres: reducible
    u = f"{0.001 / mpu:g}u"                                  # 1 mm in the scene's own unit
    _, rep_u = world.reduce_world(asset, u, rig=rig)
    assert rep_u["tolerance"] == pytest.approx(0.001 / mpu)
    assert rep_u["keys_out"] == rep["keys_out"]
    _, rep_m = world.reduce_world(asset, "0.001m", rig=rig)
    assert rep_m["keys_out"] == rep["keys_out"]


def test_usd_units_change_the_key_count(tmp_path):
    """Same file numbers, 1mm: a metre scene is 100x larger in metres than a cm scene, so it
    keeps more keys; both stay within 1 mm by UsdSkel.BakeSkinning."""
    keys = {}
    for mpu in (0.01, 1.0):
        p = usd_chain(tmp_path / f"k{mpu}.usda", meters_per_unit=mpu, keys=120)
        asset = pipeline.read(p)
        chans, rep = world.reduce_world(asset, "1mm")
        keys[mpu] = rep["keys_out"]
        asset.channels = chans
        out = tmp_path / f"k{mpu}.out.usda"
        pipeline.write(asset, out)
        codes = list(range(120))
        a, b = baked_points(p, codes), baked_points(out, codes)
        assert max(np.linalg.norm(a[k] - b[k], axis=2).max() for k in a) * mpu <= 0.001
    assert keys[0.01] < keys[1.0] and keys[0.01] < 5 * 120


def test_plug_in_after_clean_reports_shells_and_world_error(tmp_path):
    """What the ``reduce`` option does with a length: api.clean's fixes, then
    world.reduce_cleaned on the cleaned channels against the file as read."""
    from pipeline.cli import _clean_line
    p = chain_glb(tmp_path / "c.glb", mesh="skinned", keys=120)
    asset = pipeline.read(p)
    flipped = asset.channels[3]
    asset.channels[3] = flipped.replace(values=flipped.values * np.where(
        np.arange(120) % 7 == 3, -1.0, 1.0)[:, None])          # sign flips: clean fixes them
    asset.original[flipped.key] = asset.channels[3]
    report = pipeline.clean(asset)
    assert report.channels[3].sign_flips_fixed > 0
    rep = world.reduce_cleaned(asset, report, "1mm")
    assert rep["world_error"] <= 0.001 and rep["keys_out"] < rep["keys_in"]
    d = report.to_dict()
    assert d["world"]["world_error"] == rep["world_error"]
    assert all(c["keys_out"] < c["keys_in"] and 0 < c["shell_radius"] and
               0 <= c["world_error"] <= 0.001 for c in d["channels"])
    out = tmp_path / "out.glb"
    pipeline.write(asset, out)
    assert world.compare(p, out)["world_error"] <= 0.001
    report.output = str(out)
    line = _clean_line(report)
    assert re.search(r"keys 960 -> \d+, vertices moved <= 0\.\d+mm of 1mm \(worst: ", line)


def _pxr_world_points(path, rig, t):
    """Rigid mesh points at times ``t`` placed by pxr itself (ComputeLocalToWorldTransform)."""
    from pxr import Usd, UsdGeom
    stage = Usd.Stage.Open(str(path))
    tcps = stage.GetTimeCodesPerSecond()
    rows = []
    for part in rig.parts:
        prim = stage.GetPrimAtPath(part.name)
        pts = np.array(UsdGeom.PointBased(prim).GetPointsAttr().Get(Usd.TimeCode.EarliestTime()),
                       dtype=np.float64)
        ms = [np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(
            Usd.TimeCode(x * tcps))).T for x in t]
        rows.append(np.stack([pts @ m[:3, :3].T + m[:3, 3] for m in ms]))
    return np.concatenate(rows, axis=1)


@pytest.mark.parametrize("path", [
    SHARED_ASSETS / "usdz_usdwg_BoxAnimated" / "BoxAnimated.usdz",             # orient
    SHARED_ASSETS / "usd_openusd_animatedTop" / "Step6.usda",                  # 2 rotateZ per prim
    SHARED_ASSETS / "usd_usdwg_SpinningPyramids" / "Creases_SpinningPyramids.usda",  # matrix, instanced
    SHARED_ASSETS / "usd_mayausd_MovingCube" / "MovingCube.usda",               # rotateXYZ, cm
], ids=lambda p: p.stem)
def test_usd_rigid_playback_equals_pxr(path):
    """Rigid prims under xform op stacks (orient, several rotateZ ops on one prim, animated
    xformOp:transform matrices, instance proxies) are placed where pxr places them."""
    rig = world.load_rig(path)
    t = world.clip_times(rig, 0)
    v, _ = world.evaluate(rig, 0, t)
    np.testing.assert_allclose(v, _pxr_world_points(path, rig, t), atol=1e-6 * np.abs(v).max())


def test_usd_rigid_reduce_1mm_checked_by_pxr(tmp_path):
    """MovingCube (maya-usd, metersPerUnit 0.01, a rotateXYZ curve of 30 keys that holds
    one rotation while the cube translates): 1 mm drops the keys that change nothing and
    pxr's own evaluation of the written file stays within 1 mm at every key time and
    midpoint."""
    src = SHARED_ASSETS / "usd_mayausd_MovingCube" / "MovingCube.usda"
    asset = pipeline.read(src)
    rig = world.load_rig(src, asset)
    assert rig.meters_per_unit == 0.01
    chans, rep = world.reduce_world(asset, "1mm", rig=rig)
    assert rep["keys_out"] < rep["keys_in"] and rep["world_error_m"] <= 0.001
    asset.channels = chans
    out = tmp_path / "MovingCube.usda"
    pipeline.write(asset, out)
    t = world.clip_times(rig, 0)
    moved = np.linalg.norm(_pxr_world_points(src, rig, t) - _pxr_world_points(out, rig, t),
                           axis=2).max()
    assert moved * rig.meters_per_unit <= 0.001


def test_cli_reduce_length(tmp_path):
    """``rotclean clean --reduce 1mm``: the Asset path (not the glTF stream), per channel
    shell_radius and world_error in --json, the bound in the per-file line; an angle still
    goes to issue 12's reducer; --cubic with a length is a usage error."""
    src = chain_glb(tmp_path / "c.glb", mesh="skinned", keys=120)
    out = tmp_path / "out.glb"
    r = run("clean", src, "-o", out, "--reduce", "1mm", "--json")
    assert r.exit_code == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["world"]["world_error"] <= 0.001 and d["world"]["keys_out"] < 960
    assert all(0 < c["shell_radius"] and c["world_error"] <= 0.001 for c in d["channels"])
    assert world.compare(src, out)["world_error"] <= 0.001
    line = run("clean", src, "-o", tmp_path / "o2.glb", "--reduce", "0.1cm").stdout
    assert re.search(r"vertices moved <= 0\.\d+mm of 1mm", line)
    angle = json.loads(run("clean", src, "-o", tmp_path / "o3.glb", "--reduce", "0.05deg",
                           "--json").stdout)
    assert "world" not in angle and angle["channels"][0]["reduced"] == "LINEAR"
    assert run("clean", src, "-o", tmp_path / "o4.glb", "--reduce", "1mm",
               "--cubic").exit_code == 2
    bones = chain_glb(tmp_path / "bones.glb", mesh=None)
    bad = run("clean", bones, "-o", tmp_path / "o5.glb", "--reduce", "1mm")
    assert bad.exit_code == 1 and "no mesh geometry" in bad.stderr
