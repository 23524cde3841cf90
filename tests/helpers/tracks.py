"""Small synthetic tracks shared by test modules."""
from __future__ import annotations

import numpy as np

from pipeline.model import RotationChannel


def spin_pair(n: int, rate_deg: float, dt: float, flips=(),
              target: str = "</Rig/Arm.xformOp:orient>"):
    """``(before, after)``: a rotation about Y at ``rate_deg`` deg/s sampled every ``dt``
    seconds, the keys in ``flips`` negated in ``before``; ``after`` is the unflipped track."""
    t = np.arange(n) * dt
    a = np.radians(rate_deg) * t
    q = np.stack([np.zeros(n), np.sin(a / 2), np.zeros(n), np.cos(a / 2)], axis=1)
    b = q.copy()
    b[list(flips)] *= -1
    before = RotationChannel(target, t, b)
    return before, before.replace(values=q)
