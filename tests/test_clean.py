"""pipeline.clean on single channels: half-precision Euler ops unrolled over many turns are
warned about, not silently degraded; resampled grids keep the shortest-path rule."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline import core
from pipeline.clean import clean_channel
from pipeline.model import EULER, RotationChannel
from pipeline.options import CleanOptions


def _spin(turns: float, precision: str) -> RotationChannel:
    t = np.linspace(0.0, 2.0, 121)
    deg = np.linspace(0.0, 360.0 * turns, t.size)
    wrapped = (deg + 180.0) % 360.0 - 180.0              # what a +-180 exporter writes
    return RotationChannel(target="</A.xformOp:rotateZ>", times=t,
                           values=np.radians(wrapped)[:, None], representation=EULER,
                           order="z", meta={"precision": precision})


def test_half_op_unrolled_far_warns_with_the_error_it_will_carry():
    ch = _spin(12, "half")
    new, rep = clean_channel(ch)
    assert new is not ch and rep.euler_jumps_fixed > 0
    assert np.abs(np.diff(new.values[:, 0])).max() < np.radians(40)     # unrolled
    warn = [p for p in rep.problems if p.code == "precision_loss"]
    assert len(warn) == 1
    p = warn[0]
    assert p.severity == "warning" and not p.fixable and p.count > 0
    assert "reach 4320 deg" in p.message and "off by up to 2 deg" in p.message
    assert p.first_times[0] > 0.0                      # first sample past 256 deg, not key 0


def test_float_op_and_short_half_spin_do_not_warn():
    for ch in (_spin(12, "float"), _spin(0.6, "half")):
        _, rep = clean_channel(ch)
        assert not [p for p in rep.problems if p.code == "precision_loss"]


# --------------------------------------------------------------------------- resampled grids keep the shortest-path rule
def _spin_z(times, angles):
    """Quaternions (xyzw) of rotations by ``angles`` about z."""
    h = np.asarray(angles) / 2
    z = np.zeros_like(h)
    return RotationChannel(target="</Spin.xformOp:orient>", times=np.asarray(times, float),
                           values=np.stack([z, z, np.sin(h), np.cos(h)], axis=1))


def test_resampled_fast_spin_has_no_sign_flips():
    # 170 deg per key (no flips in the keys); at 1 fps the grid steps 340 deg in one sample:
    # the grid samples must still follow the shortest-path rule (rotclean check passes).
    ch = _spin_z([0.0, 0.5, 1.0], np.deg2rad([0.0, 170.0, 340.0]))
    for method in ("slerp", "bezier"):
        out, _ = clean_channel(ch, CleanOptions(resample=method, fps=1.0))
        assert out.num_keys == 2
        assert core.find_sign_flips(out.values).size == 0
        # signs only: every grid sample is still the rotation the sampler produced
        ref = core.sample_slerp(ch.times, core.fix_sign_flips(ch.values), out.times)
        if method == "slerp":
            assert np.allclose(np.abs(np.einsum("ij,ij->i", out.values, ref)), 1.0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), fps=st.sampled_from([1.0, 2.0, 5.0]))
def test_resampled_output_keeps_the_shortest_path_rule(seed, fps):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 30))
    times = np.cumsum(rng.uniform(0.05, 0.4, n))
    ch = _spin_z(times, np.cumsum(rng.uniform(-3.0, 3.0, n)))
    for method in ("slerp", "bezier"):
        out, _ = clean_channel(ch, CleanOptions(resample=method, fps=fps))
        assert core.find_sign_flips(out.values).size == 0
        assert out.times[0] == times[0] and out.times[-1] == times[-1]


def test_grid_point_snapping_onto_the_end_key_is_dropped():
    # float32 times of 100,000 keys at 120 fps end at 833.325 s; at 37 fps the last regular
    # grid point is 0.68 ms before it: within the key-snapping tolerance (1e-6 |t|) but not
    # the grid's own (2.4e-7 |t|), so it snapped onto the end key and the resample was
    # refused as "too coarse in float64"
    t = (np.arange(100_000) / 120).astype(np.float32).astype(np.float64)
    ch = _spin_z(t, np.linspace(0.0, 40.0, t.size))
    out, _ = clean_channel(ch, CleanOptions(resample="slerp", fps=37.0))
    assert np.all(np.diff(out.times) > 0)
    assert out.times[-1] == t[-1] and out.times[0] == t[0]
    grid = core.uniform_grid(t[0], t[-1], 37.0)
    assert out.num_keys == grid.size - 1     # the one near-duplicate grid point, no other


def test_cli_resampled_usd_spin_passes_check(tmp_path):
    from helpers.cli import run
    from pxr import Gf, Usd, UsdGeom
    src = tmp_path / "spin.usda"
    stage = Usd.Stage.CreateNew(str(src))
    stage.SetTimeCodesPerSecond(24)
    op = UsdGeom.Xform.Define(stage, "/Spin").AddOrientOp()
    for frame in range(25):  # 170 deg per frame about z
        h = np.deg2rad(170.0 * frame) / 2
        op.Set(Gf.Quatf(float(np.cos(h)), 0.0, 0.0, float(np.sin(h))), frame)
    stage.Save()
    dst = tmp_path / "out.usda"
    res = run("clean", str(src), "-o", str(dst), "--resample", "slerp", "--fps", "10")
    assert res.exit_code == 0, res.output
    assert run("check", str(dst)).exit_code == 0


# --------------------------------------------------------------------------- a Bezier resample checks its keys once
def _keyed_channel(rng, n, dtype, start=0.0):
    t = (start + np.arange(n) / 120.0).astype(np.float32).astype(np.float64)
    q = np.cumsum(rng.normal(size=(n, 4)) * rng.choice([0.02, 0.3]), axis=0) + [0, 0, 0, 1.0]
    q[rng.random(n) < 0.05] *= -1               # sign flips
    if rng.random() < 0.5:
        q *= rng.uniform(0.95, 1.05, (n, 1))     # non-unit keys (the clean normalizes them)
    else:
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    return RotationChannel(target="</A.xformOp:orient>", times=t, values=q.astype(dtype))


def test_bezier_resample_with_keys_checked_once_is_the_general_path(rng, monkeypatch):
    """The Bezier path of fix_channel (keys checked once, the grid placed once, the cost's
    fast paths for grids through the keys) gives the bytes and report figures of the general
    path (resample_track, then quat_resample_cost with nothing given): grids on every other
    key (60 fps, odd and even key counts), every 3 or 4 keys, partly or not on keys."""
    import importlib
    clean = importlib.import_module("pipeline.clean")   # (pipeline.clean is also a function)
    for trial in range(40):
        dtype = (np.float32, np.float64)[trial % 2]
        fps = (60.0, 60.0, 30.0, 40.0, 50.0, 37.0, 120.0, 24.0)[trial % 8]
        ch = _keyed_channel(rng, int(rng.integers(2, 500)), dtype,
                            start=float(rng.choice([0.0, 0.25, 800.0])))
        opts = CleanOptions(resample="bezier", fps=fps)
        new, rep = clean_channel(ch, opts)
        with monkeypatch.context() as m:
            m.setattr(clean, "_bezier_once", lambda *a: False)
            ref, rep_ref = clean_channel(ch, opts)
        assert np.array_equal(new.times, ref.times), trial
        assert new.values.dtype == ref.values.dtype
        assert np.array_equal(new.values, ref.values), trial
        assert abs(rep.resample_error_deg - rep_ref.resample_error_deg) <= 1e-9, trial
        assert [(p.code, p.count) for p in rep.problems] == \
            [(p.code, p.count) for p in rep_ref.problems]
        assert rep.keys_out == rep_ref.keys_out



def test_bezier_channels_sharing_times_reuse_key_buffers(rng, monkeypatch):
    """Channels sharing immutable key times, cleaned one after another, fill one pair of key
    buffers (the same bytes and figures as with fresh buffers); other times replace them
    (one pair per thread), writeable times get none, and they are freed with their times."""
    import gc
    import importlib
    import threading
    clean = importlib.import_module("pipeline.clean")
    t = (np.arange(401) / 120.0).astype(np.float32).astype(np.float64)
    t.setflags(write=False)
    opts = CleanOptions(resample="bezier", fps=60.0)
    chs = [_keyed_channel(rng, 401, dtype).replace(times=t)
           for dtype in (np.float32, np.float64, np.float32, np.float64)]
    got, seen = [], []
    for c in chs:
        got.append(clean_channel(c, opts))
        seen.append(clean._key_buffers(t))
    assert seen[0] is not None and all(b is seen[0] for b in seen)
    with monkeypatch.context() as m:             # fresh buffers for every channel
        m.setattr(clean, "_key_buffers", lambda times: None)
        for c, (new, rep) in zip(chs, got):
            ref, rep_ref = clean_channel(c, opts)
            assert np.array_equal(new.values, ref.values) and np.array_equal(new.times, ref.times)
            assert rep.resample_error_deg == rep_ref.resample_error_deg
            assert [(p.code, p.count) for p in rep.problems] == \
                [(p.code, p.count) for p in rep_ref.problems]
    other = t.copy()
    other.setflags(write=False)
    assert clean._key_buffers(other) is not seen[0]
    assert clean._key_buffers(t) is not seen[0]
    assert clean._key_buffers(t.copy()) is None
    other = np.arange(7.0)
    other.setflags(write=False)
    assert clean._key_buffers(other)[0].shape == (4, 9)
    del other                                    # (diagnostics keep the last times seen)
    gc.collect()
    assert threading.get_ident() not in clean._key_bufs


def test_snap_gives_the_key_of_every_grid_point_on_a_key(rng):
    from pipeline.clean import _snap, snap_to_keys
    t = (np.arange(1001) / 120.0).astype(np.float32).astype(np.float64)
    for fps in (60.0, 50.0, 37.0, 30.0):
        g = core.uniform_grid(t[0], t[-1], fps)
        out, at = _snap(g, t, fps)
        assert np.array_equal(out, snap_to_keys(g, t, fps))
        on = at >= 0
        assert np.array_equal(out[on], t[at[on]])
        assert not np.isin(out[~on], t).any()
        assert on.all() == (fps in (60.0, 30.0))


def test_channels_sharing_read_only_times_share_their_grid(rng):
    """glTF channels of one input accessor: the grid is placed once per rate and reused only
    for that same read-only times array; the results are those of separate grids."""
    import importlib
    clean = importlib.import_module("pipeline.clean")
    a = _keyed_channel(rng, 301, np.float32)
    t = a.times.copy()
    t.setflags(write=False)
    a = a.replace(times=t)
    b = _keyed_channel(rng, 301, np.float32).replace(times=t)
    for fps in (60.0, 50.0, 60.0):
        out_a, _ = clean_channel(a, CleanOptions(resample="bezier", fps=fps))
        out_b, _ = clean_channel(b, CleanOptions(resample="bezier", fps=fps))
        assert out_b.times is out_a.times                      # one grid
        solo, _ = clean_channel(b.replace(times=t.copy()), CleanOptions(resample="bezier", fps=fps))
        assert solo.times is not out_a.times                   # writable times: its own grid
        assert np.array_equal(solo.times, out_b.times)
        assert np.array_equal(solo.values, out_b.values)
    assert clean._placed.last[1] == 60.0


def test_a_read_only_view_of_writeable_times_is_not_cached():
    """The per-thread caches of shared key times (the placed grid, the Bezier key buffers)
    take only times no writeable array can change: a read-only view of a writeable array
    may change under them."""
    import importlib
    clean = importlib.import_module("pipeline.clean")
    base = np.arange(50) / 24.0
    view = base[:]
    view.setflags(write=False)
    assert clean._key_buffers(view) is None
    ch = RotationChannel("v", view, np.tile([0.0, 0.0, 0.0, 1.0], (50, 1)))
    assert ch.times is not view                  # (a channel copies such times itself)
    frozen = base.copy()
    frozen.setflags(write=False)
    assert clean._key_buffers(frozen) is not None
