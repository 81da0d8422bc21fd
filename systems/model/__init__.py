"""The carried object and the world it moves in: the paper's 12-state rigid
body (:class:`ObjectDynamics`, equation (1), and :class:`DiscreteObjectDynamics`,
the simulated object: its zero-order-hold step), its Z-Y-X rotations, the
obstacles and the workspace, the exact signed distance of the object to them,
the sample-and-hold of S at the ticks, and the compiled twins of the
rotation and of the RK4 step (``kernels.py``).

Frames and units: S = [position in W (m), Z-Y-X roll, pitch, yaw (rad),
velocity in O (m/s), angular velocity in O (rad/s)]; a wrench is [force in W
(N), torque in O about the centre of mass (N·m)]; obstacles are world-axis
boxes and half-space walls, the workspace a world-axis box.

The Z-Y-X rotation has one Python face (``rotations.py``: Drake's
``RollPitchYaw`` for one state of any scalar type, numpy for many at once)
and one compiled implementation for jitted callers (``kernels.py``:
:func:`rotation_and_partials`, :func:`rotation_matrix`); they agree bit for
bit (``tests/test_rotations.py``).
"""

from cotransport.systems.model.distance_kernels import box_separations, pose_rotations, sat_gaps, wall_distances
from cotransport.systems.model.discrete_object import (MAX_STEP_S, DiscreteObjectDynamics, ObjectModel, admittance_model,
                                                       model_problems, object_model)
from cotransport.systems.model.kernels import rk4_with_jacobians, rotation_and_partials, rotation_matrix
from cotransport.systems.model import object_dynamics
from cotransport.systems.model.object_dynamics import (STATE_NAMES, WRENCH_NAMES, ObjectState,
                                                       RigidBodyParameters, Wrench, cross3, discrete_step,
                                                       discrete_step_with_jacobians)
from cotransport.systems.model.obstacles import (Obstacle, ObstacleSet, box_corners, box_separation_and_gradient,
                                                 object_box_penetration, object_box_penetrations, object_surface_points,
                                                 route_over_boxes, segment_box_interval, separating_axis_gaps)
from cotransport.systems.model.rotations import rotation_matrices, rotation_matrices_and_partials, rotation_matrix_WB
from cotransport.systems.model.sampler import SampleAndHold
from cotransport.systems.model.signed_distance import box_box_separation, signed_distances, wall_signed_distances

__all__ = ["DiscreteObjectDynamics", "MAX_STEP_S", "ObjectDynamics", "ObjectModel", "ObjectState", "Obstacle",
           "ObstacleSet", "RigidBodyParameters", "STATE_NAMES", "SampleAndHold", "WRENCH_NAMES", "Wrench",
           "admittance_model", "box_box_separation", "box_corners", "box_separation_and_gradient", "box_separations",
           "cross3", "discrete_step", "discrete_step_with_jacobians", "model_problems", "object_box_penetration",
           "object_box_penetrations", "object_model", "object_surface_points", "pose_rotations", "rk4_with_jacobians",
           "rotation_and_partials", "rotation_matrices", "rotation_matrices_and_partials", "rotation_matrix",
           "rotation_matrix_WB", "route_over_boxes", "sat_gaps", "segment_box_interval", "separating_axis_gaps",
           "signed_distances", "wall_distances", "wall_signed_distances"]


def __getattr__(name: str):
    """ObjectDynamics on first use (object_dynamics' ``__getattr__`` says why)."""
    if name == "ObjectDynamics":
        return object_dynamics.ObjectDynamics
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
