"""rotclean's rotation math: numpy only, vectorized over keys.

Quaternions are float64 arrays of shape (..., 4) in (x, y, z, w) order; times are float64
seconds; angles are radians unless ``degrees=True``. Euler orders are scipy-style strings:
lowercase = extrinsic (fixed axes), uppercase = intrinsic.

This package never imports pxr, pygltflib or click.
"""
from .quat import (  # noqa: F401
    normalize, fix_sign_flips, slerp, quat_dot, quat_multiply, quat_conjugate,
    angle_between,
)
from .sampling import (  # noqa: F401
    sample_slerp, slerp_rows, sample_bezier, bezier_keys, sample_bezier_keys, sample_step,
    sample_cubicspline, uniform_grid,
)
from .euler import (  # noqa: F401
    quat_from_euler, euler_from_quat, unroll_euler, unwrap_angles, validate_order,
)
from .diagnostics import (  # noqa: F401
    find_sign_flips, count_sign_flips, find_ambiguous_180, check_quats,
    find_non_increasing_times, find_duplicate_times, find_euler_jumps, diagnose_quats, diagnose_euler,
    quat_problems, problem_at,
)
from .scan import QuatScan, scan_quats, fix_from_scan, fix_rows_from_scan, flip_parity  # noqa: F401
from .problems import Problem  # noqa: F401
from .euler_auto import (  # noqa: F401
    EULER_FILTER_MODES, euler_filter_mode, classify_euler_steps, unroll_euler_auto,
    filter_euler, in_principal_range, played_turn_steps, densify_euler, unroll_euler_keeping,
)
