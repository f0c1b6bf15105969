"""Rigid poses (SE(3)): `(..., 7)` arrays `[w, x, y, z, tx, ty, tz]` mapping `p` to `rotate(q, p) + t`.

Group algebra, matrices, the exponential map in twist coordinates `[rx, ry, rz, vx, vy, vz]`
(SciPy's `RigidTransform.from_exp_coords` order), dual quaternions, screw and decoupled
interpolation, keyframe resampling. Same contract as the quaternion functions: leading axes
broadcast, dtypes kept, exact gradients at the removable singularities.
"""

from ._algebra import (
    apply as apply,
    compose as compose,
    difference as difference,
    from_matrix as from_matrix,
    from_parts as from_parts,
    identity as identity,
    inverse as inverse,
    random as random,
    to_matrix as to_matrix,
    to_parts as to_parts,
)
from ._explog import exp as exp, log as log
from ._dual import from_dual_quaternion as from_dual_quaternion, to_dual_quaternion as to_dual_quaternion
from ._interpolate import interpolate as interpolate, resample as resample
