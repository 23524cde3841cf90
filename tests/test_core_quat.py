"""pipeline.core.quat: products, angles, sign fixing, slerp (scipy as the oracle)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation as R

from helpers import assert_same_rotation
from pipeline.core import quat
from pipeline.core.quat import (angle_between, fix_sign_flips, normalize, quat_conjugate, quat_dot,
                                quat_exp, quat_log, quat_multiply, slerp)

seeds = st.integers(0, 2**32 - 1)


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def smooth_track(rng, n, step=0.05):
    """A mocap-like continuous track: small random rotation increments."""
    rv = np.cumsum(rng.normal(0.0, step, (n, 3)), axis=0)
    return R.from_rotvec(rv).as_quat()


def loop_fix(q):
    """Reference: the shortest-path rule applied key by key."""
    out = np.array(q, dtype=np.float64)
    for i in range(1, len(out)):
        if np.dot(out[i - 1], out[i]) < 0:
            out[i] = -out[i]
    return out


# ----------------------------------------------------------------------------- basics

def test_multiply_matches_scipy_composition(rng):
    p, q = random_quats(rng, 200), random_quats(rng, 200)
    assert_same_rotation(quat_multiply(p, q), (R.from_quat(p) * R.from_quat(q)).as_quat(), 1e-12)


def test_multiply_broadcasts_and_has_identity(rng):
    p = random_quats(rng, 12).reshape(3, 4, 4)
    ident = np.array([0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(quat_multiply(p, ident), p, atol=1e-15)
    np.testing.assert_allclose(quat_multiply(ident, p), p, atol=1e-15)
    assert quat_multiply(p[:, :1], p).shape == (3, 4, 4)


def test_conjugate_is_inverse(rng):
    p = random_quats(rng, 50)
    assert_same_rotation(quat_multiply(p, quat_conjugate(p)), np.tile([0, 0, 0, 1.0], (50, 1)), 1e-12)
    assert_same_rotation(quat_conjugate(p), R.from_quat(p).inv().as_quat(), 1e-12)


def test_dot_broadcasts(rng):
    p, q = random_quats(rng, 5), random_quats(rng, 1)
    np.testing.assert_allclose(quat_dot(p, q), p @ q[0], atol=1e-15)


def test_angle_between_matches_scipy(rng):
    p, q = random_quats(rng, 300), random_quats(rng, 300)
    want = (R.from_quat(p).inv() * R.from_quat(q)).magnitude()
    np.testing.assert_allclose(angle_between(p, q), want, atol=1e-12)
    np.testing.assert_allclose(angle_between(p, -q), want, atol=1e-12)  # q ~ -q
    assert np.all((angle_between(p, q) >= 0) & (angle_between(p, q) <= np.pi))


@pytest.mark.parametrize("angle", [1e-12, 1e-8, 1e-4, np.pi - 1e-9, np.pi])
def test_angle_between_is_accurate_at_extremes(rng, angle):
    p = random_quats(rng, 20)
    axes = rng.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    q = (R.from_quat(p) * R.from_rotvec(axes * angle)).as_quat()
    np.testing.assert_allclose(angle_between(p, q), angle, rtol=1e-6, atol=1e-15)


def test_normalize_and_its_errors():
    q = normalize([[0, 0, 0, 2.0], [1.0, 1.0, 1.0, 1.0]])
    np.testing.assert_allclose(q, [[0, 0, 0, 1], [0.5, 0.5, 0.5, 0.5]])
    with pytest.raises(ValueError, match=r"zero norm quaternion at index 1"):
        normalize([[0, 0, 0, 1.0], [0, 0, 0, 0.0]])
    with pytest.raises(ValueError, match=r"non-finite quaternion at index 2"):
        normalize([[0, 0, 0, 1.0], [0, 0, 0, 1.0], [np.nan, 0, 0, 1.0]])


def test_shape_errors_are_scipy_style():
    with pytest.raises(ValueError, match=r"^Expected `quats` to have shape \(N, 4\), got \(3, 3\)$"):
        fix_sign_flips(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"Expected `p` to have shape \(\.\.\., 4\), got \(2, 3\)"):
        quat_multiply(np.zeros((2, 3)), np.zeros((2, 4)))


@given(seeds)
@settings(max_examples=60, deadline=None)
def test_exp_log_round_trip(seed):
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    v = axes * rng.choice([0.0, 1e-12, 1e-6, 0.5, 1.5, 3.1], size=(40, 1))  # |v| < pi
    np.testing.assert_allclose(quat_log(quat_exp(v)), v, atol=1e-13)
    # |v| is half the rotation angle: exp(rotvec / 2) is the rotation of rotvec
    assert_same_rotation(quat_exp(v), R.from_rotvec(2 * v).as_quat(), 1e-12)
    assert np.all(quat_log([0, 0, 0, 1.0]) == 0)


# ----------------------------------------------------------------------------- sign flips

@given(seeds, st.integers(1, 300), st.floats(0.0, 1.0))
@settings(max_examples=80, deadline=None)
def test_fix_never_changes_a_rotation_and_leaves_no_negative_dot(seed, n, flip_rate):
    rng = np.random.default_rng(seed)
    q = random_quats(rng, n)
    q[rng.random(n) < flip_rate] *= -1
    out = fix_sign_flips(q)
    assert out.shape == q.shape
    assert_same_rotation(out, q, 1e-15)
    # only signs changed, exactly
    assert np.array_equal(np.abs(out), np.abs(q))
    assert np.all(np.einsum("ij,ij->i", out[1:], out[:-1]) >= 0)
    assert np.array_equal(out[0], q[0])  # the first key is the reference
    assert np.array_equal(out, loop_fix(q))
    assert np.array_equal(fix_sign_flips(out), out)  # idempotent


def test_fix_restores_mocap_track_with_runs_of_flips(rng):
    truth = smooth_track(rng, 5000)
    truth[0] *= np.sign(truth[0, 3])
    q = truth.copy()
    # runs of flipped keys of random lengths, like an exporter that canonicalizes w >= 0
    starts = np.sort(rng.choice(np.arange(1, 5000), size=80, replace=False))
    for s in starts:
        q[s:s + rng.integers(1, 200)] *= -1
    assert (np.einsum("ij,ij->i", q[1:], q[:-1]) < 0).sum() > 50
    assert np.array_equal(fix_sign_flips(q), truth)


def test_fix_canonical_w_positive_export(rng):
    truth = smooth_track(rng, 2000, step=0.2)   # travels far: w changes sign many times
    exported = truth * np.where(truth[:, 3] < 0, -1.0, 1.0)[:, None]
    fixed = fix_sign_flips(exported)
    assert np.array_equal(fixed, truth * np.sign(truth[0, 3]))


def test_fix_carries_parity_across_chunks(rng, monkeypatch):
    monkeypatch.setattr(quat, "_CHUNK", 7)
    q = random_quats(rng, 1000)
    q[rng.random(1000) < 0.5] *= -1
    assert np.array_equal(fix_sign_flips(q), loop_fix(q))


def previous_fix(q):
    """The full-array form of the rule as fix_sign_flips computed it before it was chunked
    (dots summed ((x + y) + z) + w, the sign applied as a multiply by 1 - 2 parity)."""
    q = np.asarray(q, dtype=np.float64)
    out = q.copy()
    if len(q) > 1:
        p = q[:-1] * q[1:]
        par = np.logical_xor.accumulate(((p[:, 0] + p[:, 1]) + p[:, 2]) + p[:, 3] < 0)
        out[1:] = q[1:] * (1.0 - 2.0 * par)[:, None]
    return out


def bits(a):
    return np.ascontiguousarray(a).view(np.uint64)


def awkward_track(rng, n, flip_rate, dtype):
    """A smooth track with flipped keys, runs of flipped keys, a long all-flipped run, exact
    ties (dot 0), signed zeros and a NaN key."""
    q = smooth_track(rng, n)
    q[rng.random(n) < flip_rate] *= -1
    if n > 400:
        q[100:350] *= -1                      # a run longer than a (patched) chunk
        q[360] = [0.0, 0.0, 0.0, 1.0]
        q[361] = [-0.0, 1.0, 0.0, 0.0]        # dot exactly 0 with the previous key
        q[362] = [0.0, -1.0, -0.0, 0.0]
        q[370] = [np.nan, 0.0, 0.0, 1.0]
    return q.astype(dtype)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("flip_rate", [0.0, 0.01, 0.5])
@pytest.mark.parametrize("chunk", [None, 64])
def test_fix_matches_previous_implementation_bit_for_bit(rng, monkeypatch, dtype, flip_rate,
                                                         chunk):
    """The chunked fix (memcpy, in-place signs: none / all / gathered rows / +-1 table, and
    the output prefault for long tracks) gives the bits of the former full-array version."""
    if chunk:
        monkeypatch.setattr(quat, "_CHUNK", chunk)
    n = 5 * quat._CHUNK + 17 if chunk else 4 * quat._CHUNK + 1001   # prefault path too
    q = awkward_track(rng, n, flip_rate, dtype)
    before = q.copy()
    out = fix_sign_flips(q)
    assert out.dtype == np.float64 and out.shape == q.shape
    assert np.array_equal(bits(out), bits(previous_fix(q)))
    assert np.array_equal(bits(q), bits(before))      # input untouched


def test_fix_random_quats_every_chunk_kind(rng, monkeypatch):
    """Random unit keys with random signs: dense chunks (about half the keys negated)."""
    monkeypatch.setattr(quat, "_CHUNK", 50)
    for rate in (0.0, 0.02, 0.3, 0.5, 1.0):
        q = random_quats(rng, 1234)
        q[rng.random(1234) < rate] *= -1
        assert np.array_equal(bits(fix_sign_flips(q)), bits(previous_fix(q)))
        assert np.array_equal(fix_sign_flips(q), loop_fix(q))


@given(seeds, st.integers(2, 40), st.lists(st.sampled_from(["smooth", "random", "run", "tie"]),
                                           min_size=1, max_size=8),
       st.sampled_from([np.float64, np.float32]))
@settings(max_examples=120, deadline=None)
def test_fix_mixed_chunks_match_the_plain_rule(seed, chunk, blocks, dtype):
    """Tracks of sparse and dense stretches, long flipped runs and exact ties, cut in small
    chunks: every mix of chunks fixed in place (dense, some ending on a negated key) and runs
    gathered at the end gives the bits of the plain full-array rule (and, without ties, of the
    key-by-key loop)."""
    rng = np.random.default_rng(seed)
    parts = []
    for kind in blocks:
        m = int(rng.integers(1, 90))
        if kind == "smooth":
            p = smooth_track(rng, m)
            p[rng.random(m) < 0.03] *= -1
        elif kind == "random":
            p = random_quats(rng, m)
        elif kind == "run":
            p = smooth_track(rng, m) * -1.0
        else:   # orthogonal keys with signed zeros: dots of exactly +-0
            p = np.tile([[0.0, 0.0, 0.0, 1.0], [-0.0, 1.0, 0.0, -0.0]], (m, 1))[:m]
        parts.append(p)
    q = np.concatenate(parts).astype(dtype)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(quat, "_CHUNK", chunk)
        out = fix_sign_flips(q)
    assert np.array_equal(bits(out), bits(previous_fix(q)))
    q64 = q.astype(np.float64)
    if np.all(np.einsum("ij,ij->i", q64[1:], q64[:-1]) != 0):
        # (the loop compares with the already fixed key: at an exact tie after a negated key
        # it keeps the authored sign where the rule carries the parity)
        assert np.array_equal(out, loop_fix(q))


@pytest.mark.parametrize("flip_rate", [0.0, 0.01, 0.5])
def test_fix_in_place_and_into_out(rng, monkeypatch, flip_rate):
    """``out=quats`` fixes in place, ``out=`` another array fills it: the same bits as a new
    result, every chunk kind; a wrong ``out`` is refused."""
    monkeypatch.setattr(quat, "_CHUNK", 64)
    q = awkward_track(rng, 5 * 64 + 17, flip_rate, np.float64)
    ref = fix_sign_flips(q)
    into = np.full_like(q, 7.0)
    assert fix_sign_flips(q, out=into) is into
    assert np.array_equal(bits(into), bits(ref))
    same = q.copy()
    assert fix_sign_flips(same, out=same) is same
    assert np.array_equal(bits(same), bits(ref))
    for bad in (np.empty((len(q), 4), np.float32), np.empty((len(q) + 1, 4)),
                np.empty((4, len(q))).T):
        with pytest.raises(ValueError, match="out"):
            fix_sign_flips(q, out=bad)


@pytest.mark.parametrize("offset", [0, 1, 2, 3])
def test_fix_into_out_at_any_alignment(rng, monkeypatch, offset):
    """``out`` views starting 0-3 doubles into a buffer (chunks then start on a cache line
    of ``out`` or not): the same bits, every chunk kind."""
    monkeypatch.setattr(quat, "_CHUNK", 64)
    for flip_rate in (0.0, 0.01, 0.5):
        q = awkward_track(rng, 7 * 64 + 5, flip_rate, np.float64)
        buf = np.full(q.size + 8, 7.0)
        into = buf[offset:offset + q.size].reshape(q.shape)
        assert fix_sign_flips(q, out=into) is into
        assert np.array_equal(bits(into), bits(previous_fix(q)))
        assert np.all(buf[offset + q.size:] == 7.0) and np.all(buf[:offset] == 7.0)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_fix_output_is_aligned_and_owns_its_memory(rng, monkeypatch, dtype):
    """A long track's new output starts on a cache line; no writeable array shares its memory
    (its base buffer is read-only), so freezing it makes it immutable for code that walks
    ``.base``."""
    monkeypatch.setattr(quat, "_CHUNK", 64)
    q = random_quats(rng, 1000).astype(dtype)      # > 4 chunks: the aligned output
    out = fix_sign_flips(q)
    assert out.dtype == np.float64 and out.flags.c_contiguous and out.flags.writeable
    assert out.ctypes.data % quat._ALIGN == 0
    assert not np.shares_memory(out, q)
    b = out.base
    while isinstance(b, np.ndarray):
        assert not b.flags.writeable
        b = b.base


def test_odd_signs_is_the_running_parity(rng):
    """The word-wise running parity of toggles (8 per uint64) equals 1 - 2 xor-accumulate for
    any length, whatever the bytes past the last key hold."""
    for m in [*range(1, 40), 255, 256, 1000]:
        toggles = rng.random(m) < rng.choice([0.02, 0.5, 0.98])
        buf = np.ones(-(-m // 8) * 8, dtype=bool)      # junk (True) past the last key
        buf[:m] = toggles
        words = buf.view("<u8")
        quat._odd_signs(words, np.empty(len(words), "<u8"), np.empty(len(words), "<u8"))
        expect = 1 - 2 * np.logical_xor.accumulate(toggles).astype(np.int8)
        assert np.array_equal(buf.view(np.int8)[:m], expect)


def test_fix_tie_keeps_sign_and_small_inputs():
    q = np.array([[0, 0, 0, 1.0], [1.0, 0, 0, 0], [0, 0, 0, -1.0]])  # dots 0, then 0
    assert np.array_equal(fix_sign_flips(q), q)
    assert fix_sign_flips(np.zeros((0, 4))).shape == (0, 4)
    assert np.array_equal(fix_sign_flips([[0, 0, 0, -1.0]]), [[0, 0, 0, -1.0]])


def test_fix_does_not_modify_input(rng):
    q = random_quats(rng, 100)
    q[::3] *= -1
    before = q.copy()
    fix_sign_flips(q)
    assert np.array_equal(q, before)


# ----------------------------------------------------------------------------- slerp

def test_slerp_endpoints_and_scipy(rng):
    p, q = random_quats(rng, 200), random_quats(rng, 200)
    np.testing.assert_allclose(slerp(p, q, 0.0), p, atol=1e-15)
    assert_same_rotation(slerp(p, q, 1.0), q, 1e-14)
    for u in (0.1, 0.5, 0.77):
        want = np.array([(R.from_quat(a) * R.from_rotvec(
            u * (R.from_quat(a).inv() * R.from_quat(b)).as_rotvec())).as_quat() for a, b in zip(p, q)])
        assert_same_rotation(slerp(p, q, u), want, 1e-12)


def test_slerp_takes_the_short_way(rng):
    p, q = random_quats(rng, 100), random_quats(rng, 100)
    full = angle_between(p, q)
    for u in (0.25, 0.5):
        s = slerp(p, q, u)
        np.testing.assert_allclose(angle_between(p, s), u * full, atol=1e-12)
        np.testing.assert_allclose(angle_between(s, q), (1 - u) * full, atol=1e-12)
    assert np.all(quat_dot(p, slerp(p, q, 0.5)) >= 0)


@given(seeds, st.floats(0.0, 1.0))
@settings(max_examples=80, deadline=None)
def test_slerp_unit_and_proportional(seed, u):
    rng = np.random.default_rng(seed)
    p, q = random_quats(rng, 30), random_quats(rng, 30)
    s = slerp(p, q, u)
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(angle_between(p, s), u * angle_between(p, q), atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-300, 1e-15, 1e-10, 1e-6])
def test_slerp_tiny_angles(rng, angle):
    p = random_quats(rng, 10)
    axes = rng.normal(size=(10, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    q = (R.from_quat(p) * R.from_rotvec(axes * angle)).as_quat()
    u = np.linspace(0, 1, 10)
    s = slerp(p, q, u)
    assert np.all(np.isfinite(s))
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0, atol=1e-15)
    # at tiny angles slerp is the normalized linear blend
    lin = (1 - u)[:, None] * p + u[:, None] * q
    np.testing.assert_allclose(s, lin / np.linalg.norm(lin, axis=1, keepdims=True), atol=1e-15)


@pytest.mark.parametrize("eps", [0.0, 1e-17, 1e-12, 1e-8])
def test_slerp_near_180_degrees(eps):
    p = np.array([0, 0, 0, 1.0])
    q = normalize([1.0, 0, 0, eps])   # rotation of ~180 deg about x: p . q = eps
    for u in (0.0, 0.3, 0.5, 1.0):
        s = slerp(p, q, u)
        assert abs(np.linalg.norm(s) - 1) < 1e-15
        np.testing.assert_allclose(angle_between(p, s), u * angle_between(p, q), atol=1e-12)
    # exactly 180 deg (dot 0): q is kept, the path goes through +x
    if eps == 0.0:
        np.testing.assert_allclose(slerp(p, q, 0.5), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)


def test_slerp_broadcasts(rng):
    p = random_quats(rng, 1)[0]
    q = random_quats(rng, 6).reshape(2, 3, 4)
    u = np.linspace(0, 1, 3)
    out = slerp(p, q, u)
    assert out.shape == (2, 3, 4)
    assert_same_rotation(out[1, 2], q[1, 2], 1e-14)
    np.testing.assert_allclose(out[:, 0], np.broadcast_to(p, (2, 4)), atol=1e-15)
