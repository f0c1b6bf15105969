"""Rigid poses (SE(3)): `(..., 7)` arrays `[w, x, y, z, tx, ty, tz]` mapping `p` to `rotate(q, p) + t`.

Group algebra, matrices, the exponential map in twist coordinates `[rx, ry, rz, vx, vy, vz]`
(SciPy's `RigidTransform.from_exp_coords` order), dual quaternions, screw and decoupled
interpolation, keyframe resampling. Same contract as the quaternion functions: leading axes
broadcast, dtypes kept, exact gradients at the removable singularities.
"""

from ._algebra import apply as apply
from ._algebra import compose as compose
from ._algebra import difference as difference
from ._algebra import from_matrix as from_matrix
from ._algebra import from_parts as from_parts
from ._algebra import identity as identity
from ._algebra import inverse as inverse
from ._algebra import random as random
from ._algebra import to_matrix as to_matrix
from ._algebra import to_parts as to_parts
from ._dual import from_dual_quaternion as from_dual_quaternion
from ._dual import to_dual_quaternion as to_dual_quaternion
from ._explog import exp as exp
from ._explog import log as log
from ._interpolate import interpolate as interpolate
from ._interpolate import resample as resample
