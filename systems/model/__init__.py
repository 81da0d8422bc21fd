"""The carried object and the world it moves in: the paper's 12-state rigid
body (:class:`ObjectDynamics`, equation (1)), its Z-Y-X rotations, the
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

from cotransport.systems.model.kernels import rk4_with_jacobians, rotation_and_partials, rotation_matrix
from cotransport.systems.model.object_dynamics import (STATE_NAMES, WRENCH_NAMES, ObjectDynamics, ObjectState,
                                                       RigidBodyParameters, Wrench, cross3, discrete_step,
                                                       discrete_step_with_jacobians)
from cotransport.systems.model.obstacles import (Obstacle, ObstacleSet, box_corners, box_separation_and_gradient,
                                                 object_box_penetration, object_box_penetrations, object_surface_points,
                                                 route_over_boxes, segment_box_interval, separating_axis_gaps)
from cotransport.systems.model.rotations import rotation_matrices, rotation_matrices_and_partials, rotation_matrix_WB
from cotransport.systems.model.sampler import SampleAndHold
from cotransport.systems.model.signed_distance import box_box_separation, signed_distances, wall_signed_distances

__all__ = ["STATE_NAMES", "WRENCH_NAMES", "ObjectDynamics", "ObjectState", "Obstacle", "ObstacleSet",
           "RigidBodyParameters", "SampleAndHold", "Wrench", "box_box_separation", "box_corners",
           "box_separation_and_gradient", "cross3", "discrete_step", "discrete_step_with_jacobians",
           "object_box_penetration", "object_box_penetrations", "object_surface_points", "rk4_with_jacobians",
           "rotation_and_partials", "rotation_matrices", "rotation_matrices_and_partials", "rotation_matrix",
           "rotation_matrix_WB", "route_over_boxes", "segment_box_interval", "separating_axis_gaps", "signed_distances",
           "wall_signed_distances"]
