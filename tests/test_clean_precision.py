"""Half-precision Euler ops unrolled over many turns are warned about, not silently degraded."""
from __future__ import annotations

import numpy as np

from pipeline.clean import clean_channel
from pipeline.model import RotationChannel, EULER


def _spin(turns: float, precision: str) -> RotationChannel:
    t = np.linspace(0.0, 2.0, 121)
    deg = np.linspace(0.0, 360.0 * turns, t.size)
    wrapped = (deg + 180.0) % 360.0 - 180.0              # what a +-180 exporter writes
    return RotationChannel(target="</A.xformOp:rotateZ>", times=t,
                           values=np.radians(wrapped)[:, None], representation=EULER,
                           order="z", meta={"precision": precision})


def test_half_op_unrolled_far_warns_with_the_error_it_will_carry():
    new, rep = clean_channel(_spin(12, "half"))
    assert new is not _spin(12, "half") and rep.euler_jumps_fixed > 0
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
