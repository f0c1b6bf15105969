"""Fitting orientations and poses to measured points: `jaxquat.fit.rotation`, `jaxquat.fit.pose`.

Closed form (Horn) by default; iterative solvers from optimistix and jaxopt on the rotation
manifold; weights, robust losses, batches, diagnostics and gradients through the fit.
"""

from ._api import pose as pose
from ._api import rotation as rotation
from ._iterative import SOLVERS as SOLVERS
from ._result import FitResult as FitResult
from ._robust import LOSSES as LOSSES
from ._trajectory import TrajectoryResult as TrajectoryResult
from ._trajectory import trajectory as trajectory
