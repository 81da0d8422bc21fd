"""Compiled kernels of the MPC's hot path (numba, ``cache=True``).

* :func:`condense`: the predicted states as affine functions of the inputs,
  and :func:`condensed_cost`, from the RK4 steps' Jacobians (the model's
  compiled step, :func:`cotransport.systems.model.rk4_with_jacobians`; these
  three in ``kernels_dynamics.py``);
* the QP's rows on the predicted states, their screening and their
  projection on the condensed inputs (``kernels_rows.py``).

Tested against the numpy reference to 1e-12 (``tests/test_mpc.py``). The
first call compiles (a few seconds, cached on disk for later processes).
"""

from cotransport.systems.mpc.kernels_dynamics import affine_offsets, condense, condensed_cost
from cotransport.systems.mpc.kernels_rows import (all_finite, any_nan, box_rows, gather_rows, gather_state_rows,
                                                  smallest_indices, speed_rows, state_row_values, wall_rows)

__all__ = ["affine_offsets", "all_finite", "any_nan", "box_rows", "condense", "condensed_cost", "gather_rows",
           "gather_state_rows", "smallest_indices", "speed_rows", "state_row_values", "wall_rows"]
