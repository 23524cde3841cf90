"""Worker processes for the big channels of one file (pipeline.offload): the same output
bytes and reports as cleaning every channel in this process, whatever the number of workers;
off for ``-j 1``, in batch workers, for small files and without reduction."""
from __future__ import annotations

import pickle

import numpy as np
import pytest

import pipeline
from helpers.cli import json_lines, run
from helpers.gltf import synth_gltf
from pipeline import offload
from pipeline.model import RotationChannel
from pipeline.options import CleanOptions

OPTIONS = {
    "reduce": {"reduce": "0.05deg"},
    "reduce_cubic": {"reduce": "0.05deg", "cubic": True},
    "reduce_coarse": {"reduce": "1deg", "fix_flips": False},
}


@pytest.fixture
def small_limits(monkeypatch):
    """Offload channels of 100 keys and files of any size (the real limits need 20,000 keys
    and 8 MB)."""
    monkeypatch.setattr(offload, "MIN_KEYS", 100)
    monkeypatch.setattr(offload, "MIN_FILE_BYTES", 1)


@pytest.fixture
def remote_only():
    """Every big channel goes to a worker (this process's own share is taken)."""
    with offload._HERE:
        yield


@pytest.fixture
def chain(tmp_path):
    (tmp_path / "in").mkdir()
    return synth_gltf.mocap_chain(tmp_path / "in" / "chain.glb", joints=7, keys=400,
                                  rate=0.03, seed=11)


def _clean(src, dst, opts, workers, used=None):
    with offload.allowed(workers):
        rep = pipeline.clean_file(src, dst, options=CleanOptions(**opts))
        if used is not None:
            used.append(offload._pool is not None)
    return rep


def _channels(rep):
    return [c.to_dict() for c in rep.channels]


def test_a_pickled_channel_is_the_same_channel():
    q = np.array([[0, 0, 0, 1], [0, 0, 1, 0]], dtype=np.float32)
    q.setflags(write=False)
    ch = RotationChannel("a", np.array([0.0, 1.0]), q, meta={"default_fps": 24.0, "x": (1, 2)},
                         key=(0, 3))
    back = pickle.loads(pickle.dumps(ch))
    assert back.values.dtype == np.float32           # the stored precision travels as is
    assert np.array_equal(back.values, ch.values) and np.array_equal(back.times, ch.times)
    assert dict(back.meta) == dict(ch.meta) and back.key == (0, 3)
    assert not back.values.flags.writeable


@pytest.mark.parametrize("share", ["shared", "remote"])
@pytest.mark.parametrize("opt", sorted(OPTIONS))
def test_workers_write_the_same_file_and_report(tmp_path, chain, small_limits, opt, share,
                                                monkeypatch, request):
    monkeypatch.setattr(offload, "_usd_loaded", lambda: True)   # the forkserver (pytest
    one = _clean(chain, tmp_path / "one.glb", OPTIONS[opt], 1)  # may hold USD's threads)
    if share == "remote":
        request.getfixturevalue("remote_only")
    used = []
    two = _clean(chain, tmp_path / "two.glb", OPTIONS[opt], 3 if share == "shared" else 2,
                 used)
    assert used == [True]                            # the channels went to worker processes
    assert offload._pool is None                     # ... which stop with the block
    assert (tmp_path / "two.glb").read_bytes() == (tmp_path / "one.glb").read_bytes()
    assert _channels(two) == _channels(one)
    assert [w.to_dict() for w in two.warnings] == [w.to_dict() for w in one.warnings]


_FORKED = """
import json, sys
import pipeline
from pipeline import offload
offload.MIN_KEYS, offload.MIN_FILE_BYTES = 100, 1
src, out, opts = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
assert offload._context().get_start_method() == "fork"
reps = []
for w in (1, 2):
    with offload.allowed(w):
        r = pipeline.clean_file(src, f"{out}{w}.glb", **opts)
        reps.append([c.to_dict() for c in r.channels])
print(json.dumps(reps[0] == reps[1]))
"""


@pytest.mark.parametrize("opt", ["reduce", "reduce_cubic"])
def test_forked_workers_write_the_same_file_and_report(tmp_path, chain, opt):
    """In a fresh process (one thread, no USD) the workers are forked from it."""
    import json
    import subprocess
    import sys
    from helpers import ROOT
    r = subprocess.run([sys.executable, "-c", _FORKED, str(chain), str(tmp_path / "out"),
                        json.dumps(OPTIONS[opt])], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) is True
    assert (tmp_path / "out2.glb").read_bytes() == (tmp_path / "out1.glb").read_bytes()


def test_fix_only_and_small_files_stay_in_this_process(tmp_path, chain, monkeypatch):
    def no_pool():
        raise AssertionError("a worker pool was started")
    monkeypatch.setattr(offload, "_executor", no_pool)
    _clean(chain, tmp_path / "fix.glb", {}, 2)                        # fix only
    _clean(chain, tmp_path / "red.glb", OPTIONS["reduce"], 2)         # 8 MB limit
    # a big file whose channels all have fewer than 20,000 keys: the pool starts with the
    # file, but no channel is sent to it
    monkeypatch.undo()
    monkeypatch.setattr(offload, "MIN_FILE_BYTES", 1)
    sent = []
    real = offload._executor

    class Counting:
        def __init__(self, ex):
            self.ex = ex

        def submit(self, fn, *args):
            sent.append(fn)
            return self.ex.submit(fn, *args)
    monkeypatch.setattr(offload, "_executor", lambda: Counting(real()))
    _clean(chain, tmp_path / "red2.glb", OPTIONS["reduce"], 2)
    assert sent == [offload._noop]


def test_workers_are_forked_only_from_a_single_thread_without_usd(monkeypatch):
    import sys
    import threading
    monkeypatch.setattr(offload.threading, "active_count", lambda: 1)
    monkeypatch.setattr(offload, "_usd_loaded", lambda: False)
    assert offload._context().get_start_method() == "fork"
    monkeypatch.undo()
    monkeypatch.setattr(offload.threading, "active_count", lambda: 1)
    monkeypatch.setitem(sys.modules, "pxr.Usd", sys)           # USD loaded: its threads
    assert offload._usd_loaded()
    assert offload._context().get_start_method() == "forkserver"
    monkeypatch.undo()
    monkeypatch.setattr(offload, "_usd_loaded", lambda: False)
    ev = threading.Event()
    th = threading.Thread(target=ev.wait)
    th.start()
    try:
        assert offload._context().get_start_method() == "forkserver"   # another thread
    finally:
        ev.set()
        th.join()


def test_workers_for_follows_the_rules(monkeypatch):
    red = CleanOptions(reduce="0.1deg")
    big = 64 << 20
    assert offload.workers_for(big, red) == 1                         # not allowed
    with offload.allowed(3):
        assert offload.workers_for(big, red) == 3
        assert offload.workers_for(big, CleanOptions()) == 1          # fix only
        assert offload.workers_for(big, CleanOptions(resample="slerp", fps=30)) == 1
        assert offload.workers_for(1 << 20, red) == 1                 # small file
        assert offload.workers_for(None, red) == 1                    # size unknown
        with offload.allowed(1):
            assert offload.workers_for(big, red) == 1                 # -j 1 inside
        assert offload.workers_for(big, red) == 3
        monkeypatch.setattr(offload, "_in_worker", lambda: True)
        assert offload.workers_for(big, red) == 1                     # a batch worker


def test_the_cli_uses_workers_unless_j_1(tmp_path, chain, small_limits, monkeypatch):
    from pipeline import batch
    monkeypatch.setattr(batch, "cpus", lambda: 2)
    seen = []
    real = offload.workers_for

    def spy(size, options):
        seen.append(real(size, options))
        return seen[-1]
    monkeypatch.setattr(offload, "workers_for", spy)
    r1 = run("clean", chain, "-o", tmp_path / "a.glb", "--reduce", "0.05deg", "--json")
    r2 = run("clean", chain, "-o", tmp_path / "b.glb", "--reduce", "0.05deg", "--json",
             "-j", "1")
    assert r1.exit_code == 0 and r2.exit_code == 0, (r1.stderr, r2.stderr)
    assert seen == [2, 1]
    assert (tmp_path / "a.glb").read_bytes() == (tmp_path / "b.glb").read_bytes()
    a, b = json_lines(r1.stdout)[0], json_lines(r2.stdout)[0]
    for d in (a, b):
        d.pop("elapsed", None)
        d.pop("output", None)
    assert a == b


def _die(ch, options, default_fps, patch=False):
    import os
    os._exit(3)


def test_a_dead_worker_leaves_the_channel_to_this_process(tmp_path, chain, small_limits,
                                                           monkeypatch, remote_only):
    one = _clean(chain, tmp_path / "one.glb", OPTIONS["reduce"], 1)
    monkeypatch.setattr(offload, "_remote", _die)
    two = _clean(chain, tmp_path / "two.glb", OPTIONS["reduce"], 2)
    assert (tmp_path / "two.glb").read_bytes() == (tmp_path / "one.glb").read_bytes()
    assert _channels(two) == _channels(one)


def _poison(path, channel=3, key=5):
    """Write NaN into one key of one rotation channel of a glb (in place)."""
    import json
    import struct
    data = bytearray(path.read_bytes())
    jlen = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + jlen])
    anim = doc["animations"][0]
    acc = doc["accessors"][anim["samplers"][anim["channels"][channel]["sampler"]]["output"]]
    view = doc["bufferViews"][acc["bufferView"]]
    at = 20 + jlen + 8 + view.get("byteOffset", 0) + acc.get("byteOffset", 0) + 16 * key + 12
    struct.pack_into("<f", data, at, float("nan"))
    path.write_bytes(bytes(data))


def test_an_error_in_a_worker_reads_as_in_this_process(tmp_path, chain, small_limits):
    _poison(chain)
    msgs = []
    for workers in (1, 2):
        with pytest.raises(pipeline.errors.ChannelDataError) as exc:
            _clean(chain, tmp_path / f"{workers}.glb", OPTIONS["reduce"], workers)
        msgs.append((str(exc.value), exc.value.path, exc.value.target))
        assert not (tmp_path / f"{workers}.glb").exists()
    assert msgs[0] == msgs[1]
    assert "channels[3]" in msgs[0][0] and str(chain) in msgs[0][0]


def test_a_fix_patch_from_a_worker_is_the_local_one(chain, small_limits, remote_only):
    """(fix-only cleans are not sent to workers, but clean_channel's every result travels)"""
    from pipeline.model import KeyPatch
    asset = pipeline.read(chain)
    ch = asset.channels[2]
    from pipeline.clean import clean_channel
    local, rep_l = clean_channel(ch, CleanOptions(), patch=True)
    assert isinstance(local, KeyPatch) and local.rows.size
    with offload.allowed(2), offload.active(2):
        got, rep_w = offload.clean_channel(ch, CleanOptions(), patch=True)
        same, _ = offload.clean_channel(ch, CleanOptions(fix_flips=False, normalize=False),
                                        patch=True)
    assert same is ch                                    # unchanged: the caller's object
    assert isinstance(got, KeyPatch) and got.source is ch
    assert np.array_equal(got.rows, local.rows) and np.array_equal(got.keys, local.keys)
    assert got.keys.dtype == local.keys.dtype
    assert rep_w.to_dict() == rep_l.to_dict()


# --- what travels: a mapped channel by name, its reduction as kept indices ---------------

def _mapped_channels(path):
    from pipeline.io.gltf.reader import iter_channels, open_gltf
    doc, buffers, _, _ = open_gltf(path, mapped=True)
    return list(iter_channels(doc, buffers, path, [], stored_float=True)), buffers


def test_a_mapped_array_is_named_and_loaded_as_the_same_bytes(chain):
    from pipeline.io import mapped
    chs, _ = _mapped_channels(chain)
    ch = chs[1]
    dv, dt = mapped.describe(ch.values), mapped.describe(ch.times)
    assert dv[0] == "view" and dt[0] == "copy"       # keys in the file, times decoded from it
    for d, a in ((dv, ch.values), (dt, ch.times)):
        back = mapped.load(pickle.loads(pickle.dumps(d)))
        assert back.dtype == a.dtype and back.shape == a.shape
        assert back.tobytes() == a.tobytes() and not back.flags.writeable
    assert mapped.load(dt) is mapped.load(dt)          # decoded once per process
    assert mapped.describe(np.array(ch.values)) is None          # a copy in memory
    view = ch.values[::-1]
    assert mapped.describe(view) is None                          # negative strides
    assert mapped.describe(ch.values[3:7, 1:3])[4] == (4, 2)      # a sub-view of the file
    assert mapped.load(mapped.describe(ch.values[3:7, 1:3])).tobytes() == \
        ch.values[3:7, 1:3].tobytes()


def test_a_changed_file_is_not_mapped_again(tmp_path, chain):
    import shutil
    from pipeline.io import mapped
    src = tmp_path / "copy.glb"
    shutil.copy(chain, src)
    chs, _ = _mapped_channels(src)
    d = mapped.describe(chs[0].values)
    _poison(src)                                      # rewritten: another size or time
    import os
    os.utime(src, ns=(1, 1))
    mapped._OPENED.clear()
    with pytest.raises(mapped.StaleFile):
        mapped.load(d)


def test_a_reduced_channel_travels_as_its_kept_keys(chain):
    """The call names the channel's arrays (no keys through the pipe), the answer is the
    kept indices and the fix's kept rows, and the channel rebuilt from them here is, bit for
    bit, the one clean_channel gives in this process."""
    from pipeline.clean import clean_channel
    opts = CleanOptions(reduce="0.05deg")
    chs, _ = _mapped_channels(chain)
    took = 0
    for ch in chs:
        shipped = offload._ship(ch)
        call = pickle.dumps((shipped, opts, 30.0, True))
        assert len(call) < 2000 and ch.values.nbytes > 4000
        new, rep = pickle.loads(pickle.dumps(offload._remote(*pickle.loads(call))))
        local, rep_l = clean_channel(ch, opts, default_fps=30.0, patch=True)
        assert rep.to_dict() == rep_l.to_dict()
        got = offload._rebuilt(ch, new)
        if isinstance(new, tuple) and new[0] == "take":
            took += 1
            assert len(pickle.dumps(new)) < local.values.nbytes
        for name in ("times", "values"):
            a, b = getattr(got, name), getattr(local, name)
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
        assert got.interpolation == local.interpolation and got.meta == local.meta
    assert took == len(chs)
    assert any(offload._remote(offload._ship(ch), opts, 30.0)[0][2] is not None
               for ch in chs)                          # some kept keys were sign-fixed


def test_a_worker_that_cannot_map_the_input_gets_the_keys(tmp_path, chain, small_limits,
                                                          monkeypatch, remote_only):
    """A file a worker cannot map again (changed meanwhile): that channel is cleaned here,
    the next ones travel with their keys; same file and report."""
    one = _clean(chain, tmp_path / "one.glb", OPTIONS["reduce"], 1)
    real, sent = offload._ship, []

    def stale(ch):
        f, named = real(ch)
        named = {k: (d if d[0] != "view" else (d[0], d[1][:-1] + (d[1][-1] + 1,), *d[2:]))
                 for k, d in named.items()}
        sent.append(sorted(named))
        return f, named
    monkeypatch.setattr(offload, "_ship", stale)
    two = _clean(chain, tmp_path / "two.glb", OPTIONS["reduce"], 2)
    assert (tmp_path / "two.glb").read_bytes() == (tmp_path / "one.glb").read_bytes()
    assert _channels(two) == _channels(one)
    assert sent[0] == ["times", "values"] and sent[-1] == []    # then the arrays travel


def test_reduce_kept_without_building_reports_the_same(chain):
    from pipeline.reduce import reduce_kept, take_keys
    from pipeline.report import ChannelReport
    opts = CleanOptions(reduce="0.05deg")
    chs, _ = _mapped_channels(chain)
    for ch in chs:
        r1, r2 = (ChannelReport(target=ch.target, representation="quat", order=None,
                                interpolation=ch.interpolation, keys_in=ch.num_keys,
                                keys_out=ch.num_keys) for _ in range(2))
        new, k = reduce_kept(ch, r1, opts)
        none, k2 = reduce_kept(ch, r2, opts, build=False)
        assert none is None and np.array_equal(k, k2) and r1.to_dict() == r2.to_dict()
        assert new.values.dtype == np.float32 and not new.values.flags.writeable
        assert new.values.tobytes() == ch.values[k].tobytes()     # the stored keys
        assert take_keys(ch, k).times.tobytes() == ch.times[k].tobytes()


def test_this_process_cleans_its_share(tmp_path, chain, small_limits, monkeypatch):
    """``N`` processes: this one and ``N - 1`` workers (-j 2: one worker); a big channel
    that comes while none is cleaned here is cleaned here (the first one at least)."""
    from concurrent import futures
    real, sent, sizes = offload._ship, [], []
    monkeypatch.setattr(offload, "_ship", lambda ch: sent.append(ch.key) or real(ch))

    class Sized(futures.ProcessPoolExecutor):
        def __init__(self, max_workers=None, **kw):
            sizes.append(max_workers)
            super().__init__(max_workers=max_workers, **kw)
    monkeypatch.setattr(futures, "ProcessPoolExecutor", Sized)
    one = _clean(chain, tmp_path / "one.glb", OPTIONS["reduce"], 1)
    two = _clean(chain, tmp_path / "two.glb", OPTIONS["reduce"], 2)
    assert sizes == [1]                                 # one worker process
    assert (tmp_path / "two.glb").read_bytes() == (tmp_path / "one.glb").read_bytes()
    assert _channels(two) == _channels(one)
    assert len(two.channels) == 7 and len(sent) < 7    # the first to come is cleaned here


def test_this_process_keeps_freed_memory_when_it_cleans_a_share(tmp_path, chain, small_limits,
                                                                 monkeypatch):
    """With workers, this process cleans its share in a thread and takes the workers'
    malloc settings first (glibc: ``mallopt`` of each of ``_MALLOPT``, once); without
    workers it keeps its own."""
    import ctypes
    calls = []

    class Libc:
        def mallopt(self, param, value):
            calls.append((param, value))
            return 1
    monkeypatch.setattr(ctypes, "CDLL", lambda name: Libc())
    monkeypatch.setattr(offload, "_kept_freed", False)
    _clean(chain, tmp_path / "one.glb", OPTIONS["reduce"], 1)
    assert calls == []                                  # -j 1: no worker, nothing changed
    _clean(chain, tmp_path / "two.glb", OPTIONS["reduce"], 2)
    assert calls == list(offload._MALLOPT) and offload._kept_freed
    _clean(chain, tmp_path / "three.glb", OPTIONS["reduce"], 2)
    assert calls == list(offload._MALLOPT)              # once per process
