"""jaxquat: differentiable 3D rotations for JAX.

Quaternions are plain `(..., 4)` arrays, scalar-first `[w, x, y, z]`, Hamilton product,
active rotations (`rotate(q, v) = q v q⁻¹`); `q` and `-q` are the same orientation.
"""

from importlib.metadata import PackageNotFoundError as _PackageNotFoundError, version as _version

from ._algebra import (
    angle as angle,
    angle_between as angle_between,
    angle_between_squared as angle_between_squared,
    angle_squared as angle_squared,
    canonicalize as canonicalize,
    conjugate as conjugate,
    difference as difference,
    dot as dot,
    from_axis_angle as from_axis_angle,
    identity as identity,
    inverse as inverse,
    multiply as multiply,
    norm as norm,
    normalize as normalize,
    rotate as rotate,
    to_axis_angle as to_axis_angle,
)
from ._arc import from_two_vectors as from_two_vectors, shortest_arc as shortest_arc
from ._explog import exp as exp, log as log, power as power
from ._euler import from_euler as from_euler, to_euler as to_euler
from ._interpolate import (
    angular_acceleration as angular_acceleration,
    angular_velocity as angular_velocity,
    interpolate as interpolate,
)
from ._layout import from_xyzw as from_xyzw, to_xyzw as to_xyzw
from ._matrix import from_matrix as from_matrix, to_matrix as to_matrix
from ._mean import mean as mean
from ._random import random as random
from ._representations import (
    from_6d as from_6d,
    from_9d as from_9d,
    matrix_from_6d as matrix_from_6d,
    matrix_from_9d as matrix_from_9d,
    matrix_to_6d as matrix_to_6d,
    to_6d as to_6d,
    to_9d as to_9d,
)
from . import fit as fit, io as io, losses as losses, manifold as manifold
from . import metrics as metrics
from . import pose as pose
from ._rotvec import from_rotvec as from_rotvec, to_rotvec as to_rotvec
from ._slerp import slerp as slerp

try:
    __version__ = _version("jaxquat")
except _PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
