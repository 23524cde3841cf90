"""pipeline/io/usd_version.py: the pxr in use is checked against the oldest supported USD,
features of newer USD say so, and Blender's bundled pxr is preferred inside Blender."""
from __future__ import annotations

import sys
import types

import pytest

from pipeline.errors import MissingDependencyError, UnsupportedError
from pipeline.io import usd_version


def test_versions_spelled_as_usd_does():
    assert usd_version.version_str((0, 25, 2)) == "25.02"
    assert usd_version.version_str((0, 26, 11)) == "26.11"


def test_too_old_pxr_is_one_line_naming_both_versions():
    with pytest.raises(MissingDependencyError) as err:
        usd_version.check_version((0, 24, 11), where="/opt/old/lib/python")
    msg = str(err.value)
    assert "\n" not in msg and "24.11" in msg and "25.02" in msg and "/opt/old" in msg
    usd_version.check_version((0, 25, 2))      # Blender 4.5's: accepted
    usd_version.check_version((0, 26, 11))


def test_splines_need_a_newer_usd_and_say_so():
    old = types.SimpleNamespace(GetVersion=lambda: (0, 25, 2))     # 25.02 has no splines
    assert not usd_version.has("splines", old)
    assert usd_version.spline_source(old) is None
    with pytest.raises(UnsupportedError) as err:
        usd_version.require("splines", Usd=old, path="shot.usda")
    msg = str(err.value)
    assert msg.startswith("shot.usda: ") and "splines" in msg and "25.05" in msg and "25.02" in msg
    new = types.SimpleNamespace(GetVersion=lambda: (0, 26, 11), ResolveInfoSourceSpline=7)
    usd_version.require("splines", Usd=new)
    assert usd_version.spline_source(new) == 7


def test_import_pxr_checks_the_version_of_the_pxr_in_use():
    from pxr import Usd
    assert usd_version.import_pxr() is Usd
    assert tuple(Usd.GetVersion()) >= usd_version.OLDEST_SUPPORTED


def _fake_blender(tmp_path, monkeypatch):
    site = tmp_path / "4.5" / "python" / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    (site / "pxr").mkdir(parents=True)
    (site / "pxr" / "__init__.py").write_text("")
    bpy = types.SimpleNamespace(utils=types.SimpleNamespace(
        resource_path=lambda kind: str(tmp_path / "4.5")))
    monkeypatch.setitem(sys.modules, "bpy", bpy)
    return site


def test_no_bundled_pxr_without_bpy(monkeypatch):
    monkeypatch.setitem(sys.modules, "bpy", None)
    assert usd_version.blender_pxr_dir() is None


def test_blender_bundled_pxr_is_found(tmp_path, monkeypatch):
    site = _fake_blender(tmp_path, monkeypatch)
    assert usd_version.blender_pxr_dir() == site


def test_another_pxr_already_imported_in_blender_is_refused(tmp_path, monkeypatch):
    import pxr  # usd-core's, imported before: two USD builds in one process
    site = _fake_blender(tmp_path, monkeypatch)
    monkeypatch.setattr(sys, "path", list(sys.path))
    with pytest.raises(MissingDependencyError) as err:
        usd_version.import_pxr()
    msg = str(err.value)
    assert "two USD builds" in msg and str(site) in msg and "--no-deps" in msg
    assert "\n" not in msg
    assert sys.modules["pxr"] is pxr


def test_usd_call_traps_errors_on_a_usd_without_diagnostic_trap(monkeypatch):
    from pxr import Tf
    from pipeline.errors import FormatError
    from pipeline.io.usd import diag
    old_tf = types.SimpleNamespace(Error=Tf.Error)          # 25.02: no Tf.DiagnosticTrap
    assert isinstance(usd_version.diagnostic_trap(old_tf), usd_version._MarkTrap)
    monkeypatch.setattr(diag, "diagnostic_trap", lambda _tf: usd_version.diagnostic_trap(old_tf))
    with pytest.raises(FormatError, match=r"^x\.usda: opening: .*boom"):
        with diag.usd_call("x.usda", "opening"):
            Tf.RaiseRuntimeError("boom")
    with diag.usd_call("x.usda", "nothing wrong"):
        pass
