"""jaxquat: differentiable 3D rotations for JAX.

Quaternions are plain `(..., 4)` arrays, scalar-first `[w, x, y, z]`, Hamilton product,
active rotations (`rotate(q, v) = q v q⁻¹`); `q` and `-q` are the same orientation.
"""

from importlib.metadata import PackageNotFoundError as _PackageNotFoundError
from importlib.metadata import version as _version

from . import fit as fit
from . import io as io
from . import losses as losses
from . import manifold as manifold
from . import metrics as metrics
from . import pose as pose
from ._algebra import angle as angle
from ._algebra import angle_between as angle_between
from ._algebra import angle_between_squared as angle_between_squared
from ._algebra import angle_squared as angle_squared
from ._algebra import canonicalize as canonicalize
from ._algebra import conjugate as conjugate
from ._algebra import difference as difference
from ._algebra import dot as dot
from ._algebra import from_axis_angle as from_axis_angle
from ._algebra import identity as identity
from ._algebra import inverse as inverse
from ._algebra import multiply as multiply
from ._algebra import norm as norm
from ._algebra import normalize as normalize
from ._algebra import rotate as rotate
from ._algebra import to_axis_angle as to_axis_angle
from ._arc import from_two_vectors as from_two_vectors
from ._arc import shortest_arc as shortest_arc
from ._euler import from_euler as from_euler
from ._euler import to_euler as to_euler
from ._explog import exp as exp
from ._explog import log as log
from ._explog import power as power
from ._host import tune_host_allocator as tune_host_allocator
from ._interpolate import angular_acceleration as angular_acceleration
from ._interpolate import angular_velocity as angular_velocity
from ._interpolate import interpolate as interpolate
from ._layout import from_xyzw as from_xyzw
from ._layout import to_xyzw as to_xyzw
from ._matrix import from_matrix as from_matrix
from ._matrix import to_matrix as to_matrix
from ._mean import mean as mean
from ._random import random as random
from ._representations import from_6d as from_6d
from ._representations import from_9d as from_9d
from ._representations import matrix_from_6d as matrix_from_6d
from ._representations import matrix_from_9d as matrix_from_9d
from ._representations import matrix_to_6d as matrix_to_6d
from ._representations import to_6d as to_6d
from ._representations import to_9d as to_9d
from ._rotvec import from_rotvec as from_rotvec
from ._rotvec import to_rotvec as to_rotvec
from ._slerp import slerp as slerp

try:
    __version__ = _version("jaxquat")
except _PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
