"""The per-tick arithmetic of the twin, compiled (numba ``njit``): the one implementation.

Each function here is the body of a per-tick method elsewhere in :mod:`sim` (the classes keep
the state and the configuration, call these with their buffers, and own the docstrings that
give the equations in full):

* :mod:`sim.kernels.control`: rotations, the Cartesian impedance, the estimators (momentum
  observer, wrench map, tool compensation with its inertial term and its low-pass, F_H), the
  contact-adaptive law with its guiding scale, the command, and the controller's whole tick as
  one call over its workspace (``sim.control``);
* :mod:`sim.kernels.safety`: the reflex checks, the soft joint limits, the torque clip, and
  the monitor's whole tick as one call over its workspace (``sim.safety``);
* :mod:`sim.kernels.cell`: the world's per-tick reads (``sim.world``, the F/T sample, contact
  scans);
* :mod:`sim.kernels.screw`: the screws and the drill (``sim.screw``): thread friction, the hex
  lock's engagement and cam-out, the bit-screw wrenches and constraint forces, the impact
  check, as one call after ``mj_step1`` and one after ``mj_step2`` over the drive's table.

Compiled because a 1 ms tick of small-vector numpy is dominated by the cost of each call
(≈ 0.5 µs per ufunc on 6- and 7-vectors), not by the arithmetic: ``make bench``
(``tick_stages_us``, ``ratio_headless_to_bare``) measures the difference. Every function writes
into arrays the caller owns (no allocation) and takes float64 arrays.

Shapes and frames (all in X_B, 6-vectors [linear (3); angular (3)]): q, dq, τ (7,); M (7, 7);
J (6, 7); R (3, 3) with columns = axes; quaternions MuJoCo's [w, x, y, z].

Compiled once per machine and cached in ``__pycache__`` next to these files (numba's
``cache=True``; where that folder is not writable, each process compiles at its first call
instead, a few seconds in all). numba's cache checks each kernel's own source file only, so a
kernel calls no kernel of another module (the cached one would keep the old callee).

Not ``nogil``: a kernel of a few µs that released the GIL would have to take it back from
whatever thread took it meanwhile (the server's event loop), for up to a switch interval.
"""

from __future__ import annotations

import numba

#: the decorator of every kernel: compiled, cached on disk, NumPy's float semantics (a division
#: by zero gives inf or NaN, never an exception)
jit = numba.njit(cache=True, fastmath=False, error_model="numpy")
