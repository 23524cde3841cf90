"""The DCC export hooks in samples/hooks/, run outside the DCC."""
from __future__ import annotations

import importlib.util
import shutil
import sys
import types

import numpy as np
import pytest
from helpers import ROOT, assert_same_rotation
from helpers.cli import digest, flipped_glb, negative_dots

HOOKS = ROOT / "samples" / "hooks"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"rotclean_hook_{name}", HOOKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def usd_hook():
    return _load("usd_export_hook")


@pytest.fixture
def gltf_hook(monkeypatch):
    # None in sys.modules makes ``import bpy`` raise ImportError even where a real bpy is
    # installed (deleting the entry would import the real one)
    monkeypatch.setitem(sys.modules, "bpy", None)
    return _load("blender_gltf_hook")


def _flipped_stage(path):
    """What an exporter has in memory: an orient op with a run of negated keys."""
    from pxr import Gf, Usd, UsdGeom
    stage = Usd.Stage.CreateNew(str(path))
    op = UsdGeom.Xform.Define(stage, "/Char/Hand").AddOrientOp()
    for i, a in enumerate(np.linspace(0.0, 2.5 * np.pi, 30)):
        s = -1.0 if 10 <= i < 14 else 1.0
        op.Set(Gf.Quatf(s * np.cos(a / 2), s * np.sin(a / 2), 0.0, 0.0), Usd.TimeCode(i))
    return stage, op.GetAttr()


def _attr_quats(attr):
    ts = attr.GetTimeSamples()
    return np.array([[*attr.Get(t).GetImaginary(), attr.Get(t).GetReal()] for t in ts])


# ------------------------------------------------------------------------------ USD
def test_usd_post_export_cleans_the_stage_before_save(tmp_path, usd_hook):
    stage, attr = _flipped_stage(tmp_path / "shot.usda")
    q0 = _attr_quats(attr)
    rep = usd_hook.post_export(stage)
    assert rep.summary["sign_flips_fixed"] == 2
    stage.GetRootLayer().Save()
    assert negative_dots(tmp_path / "shot.usda") == 0
    assert_same_rotation(q0, _attr_quats(attr), atol=1e-6)


def test_usd_post_export_file_in_place_and_override(tmp_path, usd_hook):
    stage, _ = _flipped_stage(tmp_path / "a.usda")
    stage.GetRootLayer().Save()
    shutil.copy(tmp_path / "a.usda", tmp_path / "b.usda")
    assert not usd_hook.gate(tmp_path / "a.usda")
    rep = usd_hook.post_export_file(tmp_path / "a.usda")
    assert rep.output == str(tmp_path / "a.usda") and negative_dots(tmp_path / "a.usda") == 0
    assert usd_hook.gate(tmp_path / "a.usda")
    before = digest(tmp_path / "b.usda")
    rep = usd_hook.post_export_file(tmp_path / "b.usda", override=tmp_path / "b_clean.usda")
    assert digest(tmp_path / "b.usda") == before      # the export itself is untouched
    assert negative_dots(tmp_path / "b_clean.usda") == 0


def test_usd_hook_passes_options(tmp_path, usd_hook):
    stage, attr = _flipped_stage(tmp_path / "r.usda")
    rep = usd_hook.post_export(stage, resample="slerp", fps=48)  # tcps 24 -> twice the samples
    assert rep.channels[0].keys_out == 2 * 29 + 1
    assert len(attr.GetTimeSamples()) == 59


def test_maya_chaser_runs_post_export_on_the_stage(tmp_path, usd_hook):
    class FakeExportChaser:  # stands in for mayaUsd.lib.ExportChaser
        def __init__(self, factoryContext, *args, **kwargs):
            pass

    stage, attr = _flipped_stage(tmp_path / "maya.usda")
    ctx = types.SimpleNamespace(GetStage=lambda: stage)
    chaser = usd_hook._chaser_class(FakeExportChaser)(ctx)
    assert chaser.PostExport() is True
    assert chaser.stage is None
    q = _attr_quats(attr)
    assert (np.einsum("ij,ij->i", q[:-1], q[1:]) >= 0).all()


def test_maya_chaser_fails_the_export_on_bad_data(tmp_path, usd_hook):
    from pxr import Gf, Usd, UsdGeom

    class Base:
        def __init__(self, *a, **k):
            pass

    stage = Usd.Stage.CreateInMemory()
    op = UsdGeom.Xform.Define(stage, "/X").AddOrientOp()
    op.Set(Gf.Quatf(1, 0, 0, 0), Usd.TimeCode(0))
    op.Set(Gf.Quatf(0, 0, 0, 0), Usd.TimeCode(1))  # zero quaternion: not a rotation
    chaser = usd_hook._chaser_class(Base)(types.SimpleNamespace(GetStage=lambda: stage))
    assert chaser.PostExport() is False


def test_usd_register_needs_maya(usd_hook):
    with pytest.raises(ImportError):
        usd_hook.register()


# ------------------------------------------------------------------------------ glTF / Blender
class _FakeTimers:
    def __init__(self):
        self.calls = []

    def register(self, fn, first_interval=0.0):
        self.calls.append((fn, first_interval))


def _fake_bpy(background=False):
    return types.SimpleNamespace(app=types.SimpleNamespace(timers=_FakeTimers(),
                                                           background=background))


def test_blender_callback_cleans_the_file_after_the_exporter_writes_it(tmp_path, gltf_hook,
                                                                      monkeypatch):
    bpy = _fake_bpy()
    monkeypatch.setattr(gltf_hook, "bpy", bpy)
    exported = tmp_path / "export" / "anim.glb"
    exported.parent.mkdir()
    # the exporter calls the post-export callback *before* writing the file
    gltf_hook.glTF2_post_export_callback({"gltf_filepath": str(exported)})
    (job, first), = bpy.app.timers.calls
    assert first == 0.0
    assert job() == gltf_hook._POLL          # not written yet: try again later
    flipped_glb(exported)                     # ... then it writes the file
    assert negative_dots(exported) > 0
    assert job() is None                      # done
    assert negative_dots(exported) == 0


def test_blender_callback_waits_for_a_rewrite_of_an_old_export(tmp_path, gltf_hook, monkeypatch):
    import os
    bpy = _fake_bpy()
    monkeypatch.setattr(gltf_hook, "bpy", bpy)
    exported = flipped_glb(tmp_path / "anim.glb", seed=1)   # last week's export
    os.utime(exported, (1_000_000, 1_000_000))
    gltf_hook.glTF2_post_export_callback({"gltf_filepath": str(exported)})
    (job, _), = bpy.app.timers.calls
    before = digest(exported)
    assert job() == gltf_hook._POLL and digest(exported) == before  # old file left alone
    flipped_glb(exported, seed=2)
    assert job() is None and negative_dots(exported) == 0


def test_blender_deferred_clean_gives_up_after_the_deadline(tmp_path, gltf_hook):
    now = [0.0]
    job = lambda: gltf_hook._deferred_clean(str(tmp_path / "never.glb"), None, 5.0,
                                            lambda: now[0])
    assert job() == gltf_hook._POLL
    now[0] = 6.0
    assert job() is None
    assert not (tmp_path / "never.glb").exists()


def test_gltf_clean_exported_file_and_document(tmp_path, gltf_hook):
    import pygltflib
    f = flipped_glb(tmp_path / "a.glb")
    rep = gltf_hook.clean_exported_file(f)
    assert rep.ok and rep.summary["sign_flips_fixed"] > 0 and negative_dots(f) == 0
    g = pygltflib.GLTF2.load(str(flipped_glb(tmp_path / "b.glb", seed=5)))
    rep = gltf_hook.clean_document(g)
    g.save(str(tmp_path / "b_clean.glb"))
    assert rep.summary["sign_flips_fixed"] > 0 and negative_dots(tmp_path / "b_clean.glb") == 0


def test_blender_addon_metadata_and_callback_name(gltf_hook):
    # the exporter finds the callback by this exact name on the enabled add-on module
    assert callable(gltf_hook.glTF2_post_export_callback)
    assert gltf_hook.bl_info["category"] == "Import-Export"
    with pytest.raises(RuntimeError, match="outside Blender"):
        gltf_hook.glTF2_post_export_callback({"gltf_filepath": "x.glb"})


def test_blender_post_export_hook_cleans_the_written_file(tmp_path, gltf_hook, monkeypatch):
    bpy = _fake_bpy()
    monkeypatch.setattr(gltf_hook, "bpy", bpy)
    exported = tmp_path / "anim.glb"
    settings = {"gltf_filepath": str(exported)}
    ext = gltf_hook.glTF2ExportUserExtension()
    ext.pre_export_hook(settings)                     # the exporter: before gathering
    gltf_hook.glTF2_post_export_callback(settings)    # before writing: nothing to schedule
    assert bpy.app.timers.calls == [] and gltf_hook._PENDING == {}
    flipped_glb(exported)                             # the exporter writes the file
    ext.post_export_hook(settings)                    # after writing, inside the operator
    assert negative_dots(exported) == 0


def test_blender_background_mode_cleans_at_exit_without_a_timer(tmp_path, gltf_hook,
                                                                 monkeypatch, capsys):
    bpy = _fake_bpy(background=True)
    monkeypatch.setattr(gltf_hook, "bpy", bpy)
    registered = []
    monkeypatch.setattr(gltf_hook.atexit, "register", registered.append)
    exported = tmp_path / "farm.glb"
    missing = tmp_path / "never.glb"
    gltf_hook.glTF2_post_export_callback({"gltf_filepath": str(exported)})  # older exporter
    gltf_hook.glTF2_post_export_callback({"gltf_filepath": str(missing)})
    assert bpy.app.timers.calls == []                 # a pending timer hangs bpy 4.5 at exit
    assert registered == [gltf_hook.clean_pending_at_exit]   # once, for every export
    flipped_glb(exported)
    assert gltf_hook.clean_pending_at_exit() == [str(exported)]
    assert negative_dots(exported) == 0 and gltf_hook._PENDING == {}
    out = capsys.readouterr().out                     # stdout: what Blender's console shows
    assert "rotclean: farm.glb: " in out and "sign flip(s) fixed" in out
    assert f"rotclean: error: {missing} was not written" in out


# ------------------------------------------------------------------------------ Blender USD
@pytest.fixture
def blender_usd_hook(monkeypatch):
    monkeypatch.setitem(sys.modules, "bpy", None)
    return _load("blender_usd_hook")


def test_blender_usd_hook_cleans_the_stage_it_is_handed(tmp_path, blender_usd_hook, capsys):
    stage, attr = _flipped_stage(tmp_path / "shot.usda")
    q0 = _attr_quats(attr)
    hook = blender_usd_hook._hook_class(object)
    assert hook.bl_idname == "rotclean_usd_hook"
    assert hook.on_export(types.SimpleNamespace(get_stage=lambda: stage)) is True
    q = _attr_quats(attr)
    assert (np.einsum("ij,ij->i", q[:-1], q[1:]) >= 0).all()
    assert_same_rotation(q0, q, atol=1e-6)
    assert "rotclean: shot.usda: 2 sign flip(s) and 0 Euler jump(s) fixed in 1 of 1" in \
        capsys.readouterr().out


def test_blender_usd_hook_reports_data_it_cannot_clean(blender_usd_hook, capsys):
    from pxr import Usd, UsdGeom, Gf
    stage = Usd.Stage.CreateInMemory()
    op = UsdGeom.Xform.Define(stage, "/X").AddOrientOp()
    op.Set(Gf.Quatf(1, 0, 0, 0), Usd.TimeCode(0))
    op.Set(Gf.Quatf(0, 0, 0, 0), Usd.TimeCode(1))
    ctx = types.SimpleNamespace(get_stage=lambda: stage)
    assert blender_usd_hook._hook_class(object).on_export(ctx) is False
    assert "rotclean: error: " in capsys.readouterr().out


def test_blender_usd_hook_registers_through_bpy(blender_usd_hook, monkeypatch, capsys):
    with pytest.raises(RuntimeError, match="outside Blender"):
        blender_usd_hook.register()
    registered = []
    bpy = types.SimpleNamespace(types=types.SimpleNamespace(USDHook=object),
                                utils=types.SimpleNamespace(register_class=registered.append,
                                                            unregister_class=registered.remove))
    monkeypatch.setattr(blender_usd_hook, "bpy", bpy)
    blender_usd_hook.register()
    assert [c.bl_idname for c in registered] == ["rotclean_usd_hook"]
    assert "rotclean: USD export hook registered (pxr " in capsys.readouterr().out
    blender_usd_hook.unregister()
    assert registered == []
