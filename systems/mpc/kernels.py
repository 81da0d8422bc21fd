"""Compiled kernels of the MPC's hot path (numba, ``cache=True``).

* :func:`condense`: the predicted states as affine functions of the inputs,
  from the RK4 steps' Jacobians (the model's compiled step,
  :func:`cotransport.systems.model.rk4_with_jacobians`), and
  :func:`condensed_cost` (these two in ``kernels_dynamics.py``);
* the QP's rows and their screening (``kernels_rows.py``).

Tested against the numpy reference to 1e-12 (``tests/test_mpc.py``). The
first call compiles (a few seconds, cached on disk for later processes).
"""

from cotransport.systems.mpc.kernels_dynamics import condense, condensed_cost
from cotransport.systems.mpc.kernels_rows import (box_rows, obstacle_group, project_rows, rows_near_bounds,
                                                  screened_csc, smallest_indices, speed_group, speed_rows, tilt_group,
                                                  violated_rows, wall_rows)

__all__ = ["box_rows", "condense", "condensed_cost", "obstacle_group", "project_rows", "rows_near_bounds",
           "screened_csc", "smallest_indices", "speed_group", "speed_rows", "tilt_group", "violated_rows",
           "wall_rows"]
