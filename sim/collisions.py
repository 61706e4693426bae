"""Robot-on-cell contacts for the collision reflex (:mod:`sim.safety`), read from MuJoCo.

:func:`robot_on_cell` looks at the contacts of this step between a robot/tool geom and a cell
geom (boolean masks over geoms, shape (ngeom,), built once by :class:`sim.world.World`), takes
each one's normal force with ``mj_contactForce`` [N] and returns the hardest with the two geoms'
names and the deepest penetration [m] among them; :data:`~sim.safety.NO_CONTACT` when none.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from sim.kernels.cell import geom_pair_contacts
from sim.safety import NO_CONTACT, CellContact


def robot_on_cell(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    robot_geom: NDArray[np.bool_],
    cell_geom: NDArray[np.bool_],
    buf: NDArray[np.float64],
    idx: NDArray[np.int64],
) -> CellContact:
    """``buf``: a (6,) scratch array for ``mj_contactForce``; ``idx``: an int64 scratch array
    of at least ncon entries for the indices of the robot-on-cell contacts (one compiled scan,
    :func:`sim.kernels.cell.geom_pair_contacts`)."""
    con = d.contact
    g1, g2 = con.geom1, con.geom2  # (ncon,): MuJoCo's binding sizes them by ncon
    if idx.shape[0] < g1.shape[0]:
        raise ValueError(f"idx holds {idx.shape[0]} contacts, ncon is {g1.shape[0]}")
    n = geom_pair_contacts(g1, g2, robot_geom, cell_geom, idx)
    if n == 0:
        return NO_CONTACT
    best, depth, pair = 0.0, 0.0, (0, 0)
    for i in idx[:n].tolist():
        mujoco.mj_contactForce(m, d, i, buf)
        f = abs(float(buf[0]))
        depth = max(depth, -float(con.dist[i]))
        if f >= best:
            best, pair = f, (int(g1[i]), int(g2[i]))
    a, b = pair if robot_geom[pair[0]] else (pair[1], pair[0])

    def gname(g: int) -> str:
        return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"

    return CellContact(best, gname(a), gname(b), max(depth, 0.0))
