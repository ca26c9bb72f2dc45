"""REPEL: fly at v0 to the target; every neighbour closer than r_repel pushes away with
a strength growing linearly to k_repel·v0 at contact.  An example uavtraffic plugin."""
import math
from dataclasses import dataclass

import numba

from traffic_algos.algorithms.paramset import ParamSet, param
from traffic_algos.algorithms.registry import Algorithm


@dataclass(frozen=True)
class RepelParams(ParamSet):
    v0_m_s: float = param(4.0, 0.1, 20.0, "m/s", evolve=False)   # preferred speed
    r_repel_m: float = param(20.0, 3.0, 80.0, "m")                # repulsion range
    k_repel: float = param(1.0, 0.0, 3.0, "1")                    # strength, in v0 at contact


V0, R, K = (RepelParams.index(n) for n in ("v0_m_s", "r_repel_m", "k_repel"))


@numba.njit(cache=True)
def repel_control(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out):
    for c in range(3):
        out[c] = target[c] - pos[c]
    d = math.sqrt(out[0] ** 2 + out[1] ** 2 + out[2] ** 2)
    for c in range(3):                      # v0 towards the target
        out[c] = prm[V0] * out[c] / d if d > 0.0 else 0.0
    for j in range(n_nb):                   # plus a push from each close neighbour
        dx, dy, dz = pos[0] - nb_pos[j, 0], pos[1] - nb_pos[j, 1], pos[2] - nb_pos[j, 2]
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        if 0.0 < r < prm[R]:
            push = prm[K] * prm[V0] * (prm[R] - r) / prm[R] / r
            out[0] += push * dx
            out[1] += push * dy
            out[2] += push * dz


ALGORITHM = Algorithm("repel", RepelParams, repel_control,
                      "example plugin: to the target at v0, linear push from neighbours")
