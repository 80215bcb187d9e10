"""ctjax: differentiable kinematics and dynamics of the CT-3RPRS parallel robot, in JAX."""
from ctjax import _config  # noqa: F401  (enables float64 before anything else)
