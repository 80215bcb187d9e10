"""ctjax: differentiable kinematics and dynamics of the CT-3RPRS parallel robot, in JAX.

Importing ctjax switches JAX to float64 (``jax_enable_x64``); every result is float64.
The public API is re-exported here; import ``ctjax``, not its private modules.
Conventions (frames, coordinate order, units, body table) follow ``docs/conventions.md``.
"""

from ctjax._version import __version__
from ctjax.dynamics import (
    ReducedModel,
    body_jacobians,
    body_velocities,
    coriolis_matrix,
    coriolis_vector,
    forward_dynamics_lagrange,
    gravity_vector,
    kinetic_energy,
    mass_matrix,
    mass_matrix_dot,
    mass_matrix_hessian,
    multipliers,
    potential_energy,
    reduced_matrices,
    reduced_model,
)
from ctjax.geometry import (
    ACTIVE_NAMES,
    BODY_NAMES,
    COORD_NAMES,
    EFFORT_NAMES,
    PASSIVE_NAMES,
    body_inertias,
    body_masses,
    body_poses,
    constraint_residual,
    euler_to_matrix,
    home_configuration,
    joint_points,
)
from ctjax.inverse_dynamics import (
    METHODS,
    InverseDynamicsResult,
    follow_path,
    inverse_dynamics,
    inverse_dynamics_path,
    kinematic_state,
)
from ctjax.kinematics import (
    KinematicsError,
    KinematicsSolution,
    constraint_drift,
    constraint_jacobian,
    end_effector_jacobian,
    forward_kinematics,
    inverse_kinematics,
    null_space,
    null_space_dot,
    null_space_drift,
    passive_jacobian,
    singularity_measure,
    split_jacobian,
)

# trajectory optimisation
from ctjax.optimize import (
    CompiledSolver,
    SolverOptions,
    TrajOptError,
    TrajOptProblem,
    TrajOptResult,
    check_goal,
    compile_solver,
    solve,
    solve_batch,
)
from ctjax.params import Params, ParamsError, ParamsWarning, stack_params
from ctjax.runtime import PrecisionError, configure, ensure_x64  # float64 before anything else
from ctjax.trajectories import PATHS
from ctjax.virtual_work import (
    body_accelerations,
    body_wrenches,
    forward_dynamics_virtual_work,
    generalized_inertial_forces,
    reduced_model_virtual_work,
)

# isort: split
# the one backend switch ("fast" | "reference", ctjax.backend.backend); ctjax.forward_dynamics is
# the simulator's (fast)
from ctjax.backend import BACKENDS, Backend, forward_dynamics

# visualisation: workspace and singularity maps (plots live in ctjax.plots.*)
from ctjax.workspace import (
    REASONS,
    SingularityWarning,
    WorkspaceMap,
    condition_numbers,
    grid_axis,
    singularity_warning,
    workspace_map,
)

# isort: split
# simulation (batched forward simulation); the paper's Fig. 9-12 pipeline is ctjax.paper
from ctjax.simulation import (
    SINGULAR_COND,
    STATUS_NAMES,
    SimulationResult,
    interpolate_efforts,
    pd_feedback,
    rk4_step,
    rollout,
    rollout_adaptive,
    simulate,
    state_derivative,
)

# isort: split
from ctjax.paper import PaperCheck, paper_forward_check

# isort: split
# engine bridges: the package only; its modules import pin / mujoco on use.
from ctjax import bridges

__all__ = [
    "ACTIVE_NAMES", "BODY_NAMES", "COORD_NAMES", "EFFORT_NAMES", "PASSIVE_NAMES", "METHODS", "PATHS",
    "Params", "ParamsError", "ParamsWarning", "PrecisionError", "KinematicsError",
    "KinematicsSolution", "InverseDynamicsResult", "ReducedModel",
    "stack_params", "ensure_x64", "configure", "__version__",
    # geometry
    "body_poses", "body_masses", "body_inertias", "joint_points", "constraint_residual",
    "euler_to_matrix", "home_configuration",
    # kinematics
    "constraint_jacobian", "split_jacobian", "passive_jacobian", "end_effector_jacobian",
    "null_space", "null_space_dot", "null_space_drift", "constraint_drift",
    "singularity_measure", "forward_kinematics", "inverse_kinematics",
    # dynamics
    "body_velocities", "body_jacobians", "kinetic_energy", "potential_energy",
    "mass_matrix", "mass_matrix_hessian", "mass_matrix_dot", "coriolis_vector",
    "coriolis_matrix", "gravity_vector", "multipliers", "reduced_model", "reduced_matrices",
    "forward_dynamics_lagrange",
    # virtual work
    "body_accelerations", "body_wrenches", "generalized_inertial_forces",
    "reduced_model_virtual_work", "forward_dynamics_virtual_work",
    # the backend switch ("fast" | "reference")
    "BACKENDS", "Backend", "forward_dynamics",
    # inverse dynamics along motions
    "kinematic_state", "inverse_dynamics", "follow_path", "inverse_dynamics_path",
]
__all__ += ["REASONS", "SingularityWarning", "WorkspaceMap", "condition_numbers", "grid_axis",
            "singularity_warning", "workspace_map"]  # visualisation
__all__ += [  # simulation
    "STATUS_NAMES", "SINGULAR_COND", "PaperCheck", "SimulationResult", "interpolate_efforts",
    "paper_forward_check", "pd_feedback", "rk4_step", "rollout", "rollout_adaptive",
    "simulate", "state_derivative",
]
__all__ += ["bridges"]  # engine bridges
__all__ += ["TrajOptProblem", "SolverOptions", "TrajOptResult", "TrajOptError", "check_goal",
            "solve", "solve_batch", "compile_solver", "CompiledSolver"]  # trajectory optimisation

# Old names kept for one release (each read warns with the new name).
from ctjax._deprecation import deprecated_attribute as _deprecated_attribute  # noqa: E402

__getattr__ = _deprecated_attribute("ctjax", {
    "reduced_model_fast": ("ctjax.reduced_model_virtual_work", lambda: reduced_model_virtual_work),
})
