"""USDZ outputs against the old ``UsdUtils.ComplianceChecker`` rules, now UsdValidation
validators (usd-core 26.11): the validators exist, they do catch broken packages, and every
.usdz rotclean writes passes the package rules with no failure its input did not have."""
from __future__ import annotations

import zipfile

import pytest
from pxr import Usd, UsdValidation

from pipeline import api
from helpers.usd import (COMPLIANCE_VALIDATORS, USDZ_PACKAGE_VALIDATORS, compliance_validator_names,
                         load_validators, usdz_package_errors, validation_errors,
                         validation_failures)


def test_every_compliance_rule_has_registered_validators():
    names = compliance_validator_names()
    assert len(names) == 14 and len(COMPLIANCE_VALIDATORS) == 12
    validators = load_validators(names)
    assert sorted(v.GetMetadata().name for v in validators) == names
    # the package rules are the ones usdchecker runs for .usdz
    reg = UsdValidation.ValidationRegistry()
    usdz_keyword = {m.name for m in reg.GetValidatorMetadataForKeyword("UsdzValidators")}
    assert set(USDZ_PACKAGE_VALIDATORS) <= usdz_keyword
    with pytest.raises(LookupError):
        load_validators(["usdUtilsValidators:NoSuchValidator"])


def _bad_package(tmp_path):
    """A .usdz breaking every package rule: entries misaligned, one deflated, a .txt entry,
    a reference leaving the package, one to a missing file, no defaultPrim, no upAxis."""
    (tmp_path / "outside.usda").write_text('#usda 1.0\ndef Xform "O"\n{\n}\n')
    layer = ('#usda 1.0\n(\n    metersPerUnit = 1\n)\n'
             'def Xform "A" (\n    prepend references = [@./missing.usda@, '
             f'@{tmp_path / "outside.usda"}@</O>]\n)\n{{\n}}\n')
    p = tmp_path / "bad.usdz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("r.usda", layer)
        z.writestr("notes.txt", "hello" * 100, compress_type=zipfile.ZIP_DEFLATED)
    return p


def test_validators_catch_a_broken_package(tmp_path):
    p = _bad_package(tmp_path)
    found = validation_failures(p)
    expected = {
        ("usdUtilsValidators:RootPackageValidator", "ByteMisalignment"),
        ("usdUtilsValidators:RootPackageValidator", "CompressionDetected"),
        ("usdUtilsValidators:UsdzPackageValidator", "ByteMisalignment"),
        ("usdUtilsValidators:UsdzPackageValidator", "CompressionDetected"),
        ("usdUtilsValidators:FileExtensionValidator", "UnsupportedFileExtensionInPackage"),
        ("usdUtilsValidators:MissingReferenceValidator", "UnresolvableDependency"),
        ("usdValidation:CompositionErrorTest", "CompositionError"),
        ("usdValidation:StageMetadataChecker", "MissingDefaultPrim"),
        ("usdGeomValidators:StageMetadataChecker", "MissingUpAxisMetadata"),
    }
    assert expected <= found
    package_rules = {v for v, _, _ in usdz_package_errors(p)}
    assert package_rules == set(USDZ_PACKAGE_VALIDATORS)     # encapsulation warns


@pytest.mark.parametrize("name", ["euler_ops", "orient_flips", "skel_many_joints",
                                  "sublayer_root", "ops_misc", "nested_root"])
def test_synthetic_usdz_outputs_pass_the_package_rules(tmp_path, synth, name):
    src = synth[name]
    dst = tmp_path / f"{name}.usdz"
    api.clean_file(src, dst)
    assert usdz_package_errors(dst) == []
    assert validation_failures(dst) <= validation_failures(src), validation_errors(dst)
    # the package is self-contained: every layer of the stage is inside it
    stage = Usd.Stage.Open(str(dst))
    assert all(layer.anonymous or layer.identifier.startswith(str(dst))
               for layer in stage.GetUsedLayers()), [l.identifier for l in stage.GetUsedLayers()]
    before = Usd.Stage.Open(str(src))
    assert stage.GetRootLayer().defaultPrim == before.GetRootLayer().defaultPrim
    # and re-packaging the package keeps it compliant
    again = tmp_path / f"{name}.again.usdz"
    api.clean_file(dst, again)
    assert usdz_package_errors(again) == []
    assert zipfile.ZipFile(again).namelist() == zipfile.ZipFile(dst).namelist()
