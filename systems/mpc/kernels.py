"""Compiled kernels of the MPC's hot path (numba, ``cache=True``).

* :func:`rk4_with_jacobians`: the RK4 step f(S, u) of equation (3) and its
  exact Jacobians for the N stages at once, the same arithmetic as
  :func:`cotransport.systems.object_dynamics.discrete_step_with_jacobians`
  (the numpy reference, itself checked against AutoDiffXd), written per
  sample with explicit loops;
* :func:`condense`: the predicted states as affine functions of the inputs,
  and :func:`condensed_cost` (these three in ``kernels_dynamics.py``);
* the QP's rows on the predicted states, their screening and their
  projection on the condensed inputs (``kernels_rows.py``).

Tested against the numpy reference to 1e-12 (``tests/test_mpc.py``). The
first call compiles (a few seconds, cached on disk for later processes).
"""

from cotransport.systems.mpc.kernels_dynamics import (affine_offsets, condense, condensed_cost, rk4_with_jacobians,
                                                       rotation_and_partials)
from cotransport.systems.mpc.kernels_rows import (all_finite, any_nan, box_rows, gather_rows, gather_state_rows,
                                                  smallest_indices, speed_rows, state_row_values, wall_rows)

__all__ = ["affine_offsets", "all_finite", "any_nan", "box_rows", "condense", "condensed_cost", "gather_rows",
           "gather_state_rows", "rk4_with_jacobians", "rotation_and_partials", "smallest_indices", "speed_rows",
           "state_row_values", "wall_rows"]
