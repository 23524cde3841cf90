"""The glTF streaming path of ``clean_file`` (``gltf.stream_file``): the same file and report
as read + clean + write, with one channel decoded at a time from a memory-mapped input."""
from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest

import pipeline
from helpers.gltf import REAL, assert_valid, copy_sample, make_synth, synth_gltf
from pipeline.clean import clean_channel
from pipeline.errors import ChannelDataError, FormatError
from pipeline.io import gltf
from pipeline.model import KeyPatch
from pipeline.options import CleanOptions

INPUTS = [("real", n) for n in sorted(REAL)] + [("synth", n) for n in synth_gltf.SAMPLES]
OPTIONS = {
    "fix": {},
    "bezier30": {"resample": "bezier", "fps": 30},
    "slerp24_float": {"resample": "slerp", "fps": 24, "output_float": True},
    "no_flips": {"fix_flips": False},
}


def _input(kind, name, tmp_path):
    return copy_sample(name, tmp_path) if kind == "real" else make_synth(name, tmp_path)


def _reference(src, dst, opts):
    """What read + clean + write (the in-memory API) produces."""
    asset = pipeline.read(src)
    report = pipeline.clean(asset, opts)
    pipeline.write(asset, dst, options=opts)
    return report


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _channel_dicts(report):
    return [c.to_dict() for c in report.channels]


@pytest.mark.parametrize("kind,name", INPUTS)
@pytest.mark.parametrize("opt", sorted(OPTIONS))
def test_stream_writes_the_same_bytes_as_read_clean_write(tmp_path, kind, name, opt):
    src = _input(kind, name, tmp_path / "in")
    opts = CleanOptions(**OPTIONS[opt])
    (tmp_path / "api").mkdir()
    (tmp_path / "stream").mkdir()
    ref = _reference(src, tmp_path / "api" / src.name, opts)
    rep = pipeline.clean_file(src, tmp_path / "stream" / src.name, options=opts)
    api, stream = _files(tmp_path / "api"), _files(tmp_path / "stream")
    assert sorted(api) == sorted(stream)
    for fname in api:
        assert stream[fname] == api[fname], fname
    assert _channel_dicts(rep) == _channel_dicts(ref)
    assert [str(w) for w in rep.warnings] == [str(w) for w in ref.warnings]
    assert rep.output == str(tmp_path / "stream" / src.name)


def test_stream_outputs_pass_the_validator(tmp_path):
    outs = []
    for kind, name in INPUTS:
        src = _input(kind, name, tmp_path / "in")
        for opt in ("fix", "bezier30"):
            out = tmp_path / "out" / opt / name / src.name
            out.parent.mkdir(parents=True)
            pipeline.clean_file(src, out, **OPTIONS[opt])
            outs.append(out)
    assert_valid(*outs)


def test_stream_in_place_equals_api_result(tmp_path):
    src = make_synth("shared", tmp_path / "a")
    ref_dir = tmp_path / "ref"
    ref_dir.mkdir()
    _reference(src, ref_dir / src.name, CleanOptions(resample="slerp", fps=10))
    before = src.read_bytes()
    rep = pipeline.clean_file(src, in_place=True, resample="slerp", fps=10)
    assert rep.output == str(src)
    assert src.read_bytes() != before
    assert src.read_bytes() == (ref_dir / src.name).read_bytes()


def test_stream_in_place_glb_replaces_the_mapped_input(tmp_path):
    src = make_synth("mocap_chain", tmp_path)  # .glb: the BIN chunk is read from the mapping
    ref = tmp_path / "ref.glb"
    _reference(src, ref, CleanOptions())
    pipeline.clean_file(src, in_place=True)
    assert src.read_bytes() == ref.read_bytes()
    again = pipeline.clean_file(src, in_place=True)  # nothing left to fix
    assert again.summary["channels_changed"] == 0
    assert src.read_bytes() == ref.read_bytes()


def test_stream_dry_run_writes_nothing_and_reports_the_same(tmp_path):
    src = make_synth("mocap_chain", tmp_path / "in")
    ref = _reference(src, tmp_path / "ref.glb", CleanOptions())
    rep = pipeline.clean_file(src, dry_run=True)
    assert rep.dry_run and rep.output is None
    assert _channel_dicts(rep) == _channel_dicts(ref)
    assert sorted(p.name for p in src.parent.iterdir()) == [src.name]


def test_stream_decodes_one_channel_at_a_time(tmp_path):
    """Each channel ``fn`` saw (and its cleaned result) is freed before the next is decoded;
    no float64 copy of a float32 track is made."""
    src = synth_gltf.mocap_chain(tmp_path / "m.glb", joints=6, keys=500, rate=0.05, seed=7)
    seen: list[weakref.ref] = []
    alive_at_call = []

    def fn(ch):
        gc.collect()
        alive_at_call.append(sum(r() is not None for r in seen))
        new, _ = clean_channel(ch)
        seen.extend([weakref.ref(ch), weakref.ref(new)])
        # a FLOAT output is cleaned in its stored float32: the fixed array is the encoded
        # payload the writer keeps; a float64 one would be a decoded copy and must go
        assert new.values.dtype == np.float32
        return new
    gltf.stream_file(src, tmp_path / "o.glb", fn)
    assert len(alive_at_call) == 6
    assert alive_at_call == [0] * 6
    gc.collect()
    assert all(r() is None for r in seen)


def test_stream_shares_decoded_key_times_between_channels(tmp_path):
    src = synth_gltf.mocap_chain(tmp_path / "m.glb", joints=5, keys=300, seed=8)
    times = []
    gltf.stream_file(src, None, lambda ch: times.append(ch.times) or ch)
    assert len(times) == 5 and all(t is times[0] for t in times)
    assert not times[0].flags.writeable


def test_stream_unchanged_file_round_trips(tmp_path):
    src = make_synth("cubic", tmp_path / "in")
    out = tmp_path / "out.glb"
    gltf.stream_file(src, out, lambda ch: ch)
    a, b = pipeline.read(src), pipeline.read(out)
    assert [c.target for c in a.channels] == [c.target for c in b.channels]
    for x, y in zip(a.channels, b.channels):
        assert np.array_equal(x.times, y.times) and np.array_equal(x.values, y.values)
        assert np.array_equal(x.in_tangents, y.in_tangents)


def test_stream_errors_name_the_input(tmp_path):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00")
    with pytest.raises(FormatError) as ei:
        pipeline.clean_file(bad, tmp_path / "o.glb")
    assert str(bad) in str(ei.value)
    rng = np.random.default_rng(3)
    src = synth_gltf.mocap_chain(tmp_path / "n.glb", joints=2, keys=50, seed=9)
    asset = pipeline.read(src)
    idx = int(rng.integers(1, 49))

    def poison(ch):
        v = ch.values.copy()
        v[idx] = np.nan
        return ch.replace(values=v)
    with pytest.raises(ChannelDataError) as ei:
        gltf.stream_file(src, tmp_path / "o2.glb", lambda ch: clean_channel(poison(ch))[0])
    assert f"key {idx}" in str(ei.value) and asset.channels[0].target in str(ei.value)
    assert not (tmp_path / "o2.glb").exists()


@pytest.mark.parametrize("rate", [0.003, 0.3])
def test_stream_fix_only_keeps_float_outputs_as_patches(tmp_path, monkeypatch, rate):
    """A fix-only clean keeps a changed FLOAT output as the stored keys plus the few keys that
    changed (rebuilt when written; dense changes are kept whole): the file is the one the
    whole new arrays and the in-memory API give, byte for byte, with the same report."""
    from pipeline.io.gltf import stream
    src = synth_gltf.mocap_chain(tmp_path / "m.glb", joints=5, keys=3000, rate=rate, seed=21)
    kinds = []
    real = stream._patched

    def spy(orig, new, payload):
        got = real(orig, new, payload)
        kinds.append("patch" if got.build is not None else "whole")
        # clean_file hands over the changed keys (no bitwise compare of every key)
        assert isinstance(new, KeyPatch) and new.source is orig
        return got
    monkeypatch.setattr(stream, "_patched", spy)
    rep = pipeline.clean_file(src, tmp_path / "patched.glb")
    patched_kinds, kinds[:] = list(kinds), []
    monkeypatch.setattr(stream, "_PATCH_FRACTION", 10**12)     # never a patch
    pipeline.clean_file(src, tmp_path / "whole.glb")
    assert set(kinds) == {"whole"}
    ref = _reference(src, tmp_path / "api.glb", CleanOptions())
    data = (tmp_path / "patched.glb").read_bytes()
    assert data == (tmp_path / "whole.glb").read_bytes() == (tmp_path / "api.glb").read_bytes()
    assert data != src.read_bytes()
    assert _channel_dicts(rep) == _channel_dicts(ref)
    assert len(patched_kinds) == 5
    assert set(patched_kinds) == ({"patch"} if rate < 0.01 else {"whole"})


def _fill_pieces(rng):
    """Buffer pieces with payloads that have a ``fill`` (the stream's patches), bigger or
    smaller or of another dtype than the one before, between plain bytes and an encoded
    payload."""
    from pipeline.io.gltf import binary as gb
    from pipeline.io.gltf.plan import Payload

    def patch(n, ctype=gb.FLOAT, ncomp=4):
        dtype, norm = gb.DTYPES[ctype], ctype != gb.FLOAT
        old = (rng.uniform(-0.99, 0.99, size=(n, ncomp)) * (32767 if norm else 1)).astype(dtype)
        rows = np.sort(rng.choice(n, max(1, n // 10), replace=False))
        keys = old[rows][::-1].copy()

        def build():           # the values the encoder rounds back to the stored ones
            out = old.copy()
            out[rows] = keys
            return out / 32767.0 if norm else out

        def fill(out):
            np.copyto(out, old)
            out[rows] = keys
        return Payload(build, ctype, norm, n, ncomp, fill=fill)
    return [b"glTF header", patch(500), patch(2000), b"\0" * 3, patch(30), patch(40, ncomp=1),
            Payload(None, gb.FLOAT, False, 3, 4, encoded=np.ones((3, 4), np.float32)),
            patch(700, gb.SHORT), patch(2500)]


def test_write_chunks_builds_fill_payloads_in_one_buffer_with_the_same_bytes(rng):
    """plan.write_chunks: payloads with a ``fill`` are built in one reused buffer: the file
    holds exactly ``join_pieces`` of the same pieces."""
    import io
    from pipeline.io.gltf.plan import Payload, join_pieces, write_chunks
    pieces = _fill_pieces(rng)
    f = io.BytesIO()
    write_chunks(f, pieces)
    assert f.getvalue() == join_pieces(pieces)
    assert len(f.getvalue()) == sum(p.nbytes if isinstance(p, Payload) else len(p) for p in pieces)


def test_write_chunks_starts_the_writeback_of_what_it_wrote(tmp_path, rng, monkeypatch):
    """Every _WRITEBACK_EVERY bytes written to a real file are handed to the OS at once
    (posix_fadvise DONTNEED: start writing back), in consecutive ranges from where the
    writes started, after a flush (the bytes are in the file); the file is the same."""
    import os
    from pipeline.io.gltf import plan
    pieces = _fill_pieces(rng)
    calls = []

    def spy(fd, offset, length, advice):
        assert advice == os.POSIX_FADV_DONTNEED
        assert os.fstat(fd).st_size >= offset + length        # flushed before
        calls.append((offset, length))
    monkeypatch.setattr(plan, "_WRITEBACK_EVERY", 1000)
    monkeypatch.setattr(os, "posix_fadvise", spy)
    out = tmp_path / "o.bin"
    with open(out, "wb") as f:
        f.write(b"head")
        plan.write_chunks(f, pieces)
    data = out.read_bytes()
    assert data == b"head" + plan.join_pieces(pieces)
    assert len(calls) >= 3 and calls[0][0] == 4
    assert all(a + n == b for (a, n), (b, _) in zip(calls, calls[1:]))
    assert all(n >= 1000 for _, n in calls) and calls[-1][0] + calls[-1][1] <= len(data)


def test_stream_fix_of_non_unit_keys_and_180_degree_steps_is_the_api_file(tmp_path, rng):
    """The KeyPatch path with every kind of change: normalized keys inside and outside
    negated runs, a kept ~180 degree step (runs fixed on each side), sparse and dense flips,
    and an untouched channel: the same file and report as read + clean + write."""
    from pipeline.core import fix_sign_flips
    base = synth_gltf.mocap_chain(tmp_path / "base.glb", joints=4, keys=2000, rate=0.01,
                                  seed=5)
    asset = pipeline.read(base)
    for i, ch in enumerate(asset.channels):
        q = np.array(ch.values, dtype=np.float64)
        if i == 0:
            q[rng.choice(len(q), 25, replace=False)] *= 1.02          # non-unit keys
        elif i == 1:
            q[700] = [0.5, 0.5, 0.5, 0.5]
            q[701] = [0.5, -0.5, 0.5, -0.5]                           # ambiguous step
            q[rng.choice(len(q), 10, replace=False)] *= 0.97
        elif i == 2:
            q[rng.random(len(q)) < 0.4] *= -1                         # dense flips
        else:
            q = fix_sign_flips(q)                                     # nothing to fix
        asset.channels[i] = ch.replace(values=q)
    src = tmp_path / "in" / "edited.glb"
    src.parent.mkdir()
    pipeline.write(asset, src)
    ref = _reference(src, tmp_path / "api.glb", CleanOptions())
    rep = pipeline.clean_file(src, tmp_path / "stream.glb")
    assert (tmp_path / "stream.glb").read_bytes() == (tmp_path / "api.glb").read_bytes()
    assert _channel_dicts(rep) == _channel_dicts(ref)
    by = {c.target: c for c in rep.channels}
    assert sum(c.non_unit_fixed for c in by.values()) >= 30
    assert any(p.code == "ambiguous_180" for c in by.values() for p in c.problems)
    assert sorted(c.samples_changed > 0 for c in by.values()) == [False, True, True, True]
