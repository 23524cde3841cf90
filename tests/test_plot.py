"""pipeline.plot: the numbers behind the plot, and the PNG it writes."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from pipeline import plot
from pipeline.errors import MissingDependencyError, OptionError
from pipeline.model import RotationChannel

from helpers.cli import USD_FLIP
from helpers.tracks import spin_pair

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _spin(n=40, rate_deg=90.0, dt=0.1, flips=()):
    """A rotation about Y at ``rate_deg`` deg/s; keys in ``flips`` negated."""
    return spin_pair(n, rate_deg, dt, flips)


def _euler_wrap():
    """rotateZ that wraps 170 -> -170 (i.e. +20 deg) and its unrolled version."""
    t = np.arange(6) / 24
    deg = np.array([130.0, 150.0, 170.0, -170.0, -150.0, -130.0])
    before = RotationChannel("</Rig/Wheel.xformOp:rotateZ>", t, np.radians(deg)[:, None],
                             representation="euler", order="z")
    after = before.replace(values=np.radians(np.array([130, 150, 170, 190, 210, 230.0]))[:, None])
    return before, after


def test_angular_speed_of_a_constant_spin_and_of_a_flip():
    before, after = _spin(flips=[20, 21])
    t, s_after = plot.angular_speed(after)
    assert np.allclose(s_after, 90.0, rtol=1e-9)
    assert np.allclose(t, 0.5 * (after.times[:-1] + after.times[1:]))
    _, s_before = plot.angular_speed(before)
    # stepping into and out of the negated run sweeps the long way: 360 - 9 deg per 0.1 s
    assert np.allclose(s_before[[19, 21]], (360.0 - 9.0) / 0.1)
    assert np.allclose(np.delete(s_before, [19, 21]), 90.0)


def test_angular_speed_of_an_euler_wrap():
    before, after = _euler_wrap()
    _, sb = plot.angular_speed(before)
    _, sa = plot.angular_speed(after)
    assert np.allclose(sa, 20.0 * 24, rtol=1e-6)               # 20 deg per frame
    assert np.isclose(sb[2], 340.0 * 24, rtol=1e-6)            # the wrap spins back 340 deg
    assert np.allclose(np.delete(sb, 2), 20.0 * 24, rtol=1e-6)


def test_step_channels_have_no_speed_between_keys():
    before, _ = _spin()
    _, s = plot.angular_speed(before.replace(interpolation="STEP"))
    assert np.all(s == 0)


def test_flip_and_jump_times():
    before, after = _spin(flips=[20, 21])
    assert plot.flip_times(before).tolist() == [before.times[20], before.times[22]]
    assert plot.flip_times(after).size == 0
    eb, ea = _euler_wrap()
    assert plot.jump_times(eb).tolist() == [eb.times[3]]
    assert plot.jump_times(ea).size == 0


def test_plot_marks_exactly_what_inspect_reports():
    """Same detector as inspect: a ~180 deg step (dot ~ 0) is ambiguous, not a flip, and
    is not marked; the real flips are."""
    from pipeline.clean import inspect_channel
    before, _ = _spin(n=12, rate_deg=90.0, dt=0.1, flips=[6])
    q = before.values.copy()
    q[9] = [0.0, -q[8][3], 0.0, q[8][1]]          # orthogonal to key 8: dot exactly 0
    ch = before.replace(values=q)
    rep = inspect_channel(ch)
    flips = next(p for p in rep.problems if p.code == "sign_flips")
    amb = next(p for p in rep.problems if p.code == "ambiguous_180")
    marked = plot.flip_times(ch)
    assert marked.tolist() == [ch.times[i] for i in flips.first_indices]
    assert not set(ch.times[list(amb.first_indices)]) & set(marked.tolist())


def test_select_channels_by_exact_glob_and_substring():
    a = _spin()
    b = _euler_wrap()
    pairs = [a, b]
    assert plot.select_channels(pairs, ["</Rig/Wheel.xformOp:rotateZ>"]) == [b]
    assert plot.select_channels(pairs, ["*orient*"]) == [a]
    assert plot.select_channels(pairs, ["Wheel", "Arm"]) == [b, a]
    with pytest.raises(OptionError, match="no rotation channel matches 'Leg'.*Wheel"):
        plot.select_channels(pairs, ["Leg"])
    same = (a[0], a[0])
    assert plot.select_channels([same, b], None) == [b, same]    # changed channels first
    assert len(plot.select_channels([b] * 10, None, max_channels=3)) == 3


def _png_pixels(path):
    from matplotlib import image
    return image.imread(str(path))


def test_plot_channels_writes_a_nontrivial_png(tmp_path):
    out = tmp_path / "p.png"
    plot.plot_channels([_spin(flips=[20, 21]), _euler_wrap()], out, title="test")
    data = out.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    px = _png_pixels(out)
    assert px.shape[0] > 400 and px.shape[1] > 800          # two rows of panels
    rgb = px[..., :3].reshape(-1, 3)
    colors = np.unique((rgb * 255).astype(np.uint8), axis=0)
    assert len(colors) > 50                                  # curves, not a blank canvas
    reddish = (rgb[:, 0] > 0.8) & (rgb[:, 1] < 0.5) & (rgb[:, 2] < 0.5)
    assert reddish.sum() > 50                                # the flip markers are drawn


def test_plot_channels_needs_something_to_plot(tmp_path):
    with pytest.raises(OptionError, match="nothing to plot"):
        plot.plot_channels([], tmp_path / "p.png")


def test_two_key_channels_get_a_readable_speed_panel(tmp_path):
    """With 2 keys the speed is one value over one interval: drawn as a step across the
    whole interval (a line through interval midpoints would be a single invisible dot)."""
    before, after = _spin(n=2, rate_deg=90.0, dt=1.0)
    out = tmp_path / "two.png"
    plot.plot_channels([(before, after)], out)
    px = _png_pixels(out)[..., :3]
    right = px[:, px.shape[1] // 2:]       # the speed panel
    purple = (np.abs(right - np.array([0x94, 0x67, 0xbd]) / 255).max(axis=-1) < 0.08)
    cols = np.flatnonzero(purple.any(axis=0))
    assert cols.size and cols.max() - cols.min() > right.shape[1] * 0.5, cols


def test_plot_of_a_file_without_animated_rotations_exits_1_and_says_why(tmp_path):
    from helpers.cli import run
    src = tmp_path / "static.usda"
    src.write_text('#usda 1.0\ndef Xform "A" {\n  float3 xformOp:rotateXYZ = (0, 90, 0)\n'
                   '  uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]\n}\n')
    r = run("plot", src, "-o", tmp_path / "p.png")
    assert r.exit_code == 1, r.output
    assert r.stderr.strip().splitlines()[0] == (
        f"rotclean: error: {src}: nothing to plot: the file has no animated rotation channels")
    assert not (tmp_path / "p.png").exists()


def test_plot_file_on_a_real_sample(tmp_path):
    out = tmp_path / "tri.png"
    rep = plot.plot_file(USD_FLIP, out)
    assert rep.output == str(out) and rep.summary["sign_flips_fixed"] == 1
    assert out.read_bytes()[:8] == PNG_SIGNATURE
    with pytest.raises(OptionError, match=r"must be a \.png"):
        plot.plot_file(USD_FLIP, tmp_path / "tri.jpg")


def test_missing_matplotlib_is_a_clear_error(tmp_path, monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'rotclean\[plot\]'"):
        plot.plot_channels([_spin()], tmp_path / "p.png")
    assert not (tmp_path / "p.png").exists()
