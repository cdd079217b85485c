"""Linear-inverted-pendulum walking MPC as a strict hierarchy (the LIPMWALK family).

The problem of qpsolvers/mpc_qpbenchmark's ``LIPMWALK`` (built there with the ``qpmpc``
package), written out here without that dependency: one axis of the linear inverted
pendulum as a third-order integrator, state ``x = (p, v, a)`` (CoM position, velocity,
acceleration), jerk input ``u``, sampling period ``T``:

    x_{k+1} = A x_k + B u_k,   A = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]],
                               B = [T^3/6, T^2/2, T],
    ZMP_k = C x_k,             C = [1, 0, -h/g].

Decision variables ``z = (x_0, ..., x_N, u_0, ..., u_{N-1})``, ``n = 3 (N+1) + N = 67``
for ``N = 16``. Levels:

1. initial state ``x_0 = x_init`` and the dynamics (``3 + 3N = 51`` equality rows);
2. the ZMP inside the support interval at ``k = 0..N-1`` (``N = 16`` inequality rows);
   the intervals are footstep-like: single support on one foot, a double-support phase
   spanning both feet, the next foot further ahead; step timings vary per instance;
3. tracking: the ZMP follows the centre of the support interval (``k = 1..N``) and the
   CoM velocity a walking speed (``k = 1..N``);
4. a small input regularisation ``w u_k = 0``.

``instance(seed)`` for ``seed = 0..5`` gives six different problems (initial states, step
timings and lengths, CoM heights, walking speeds).
"""

from __future__ import annotations

import numpy as np

from solver import Level

__all__ = ["N_STEPS", "N_VARS", "lipm_matrices", "lipm_hierarchy", "instance", "SEEDS"]

N_STEPS = 16
N_VARS = 3 * (N_STEPS + 1) + N_STEPS   # 67
G = 9.81
SEEDS = tuple(range(6))


def lipm_matrices(T: float, h: float):
    """``A``, ``B``, ``C`` of the discretised LIPM (jerk input)."""
    A = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    B = np.array([T ** 3 / 6, T * T / 2, T])
    C = np.array([1.0, 0.0, -h / G])
    return A, B, C


def support_intervals(n: int, first_switch: int, ss: int, ds: int, step: float,
                      half_foot: float):
    """ZMP interval ``[lo_k, hi_k]`` per step: the support foot shifts by ``step`` every
    ``ss + ds`` steps; during the ``ds`` double-support steps the interval spans both."""
    lo, hi = np.empty(n), np.empty(n)
    foot = 0.0
    k_switch = first_switch
    for k in range(n):
        if k >= k_switch + ds + ss:
            foot += step
            k_switch += ds + ss
        if k_switch <= k < k_switch + ds:   # double support: both feet
            lo[k], hi[k] = foot - half_foot, foot + step + half_foot
        elif k >= k_switch + ds:           # single support on the next foot
            lo[k], hi[k] = foot + step - half_foot, foot + step + half_foot
        else:                              # still on the current foot
            lo[k], hi[k] = foot - half_foot, foot + half_foot
    return lo, hi


def lipm_hierarchy(x_init, T: float = 0.1, h: float = 0.8, first_switch: int = 3,
                   ss: int = 6, ds: int = 2, step: float = 0.2, half_foot: float = 0.05,
                   speed: float = 0.3, reg: float = 1e-3, N: int = N_STEPS) -> list[Level]:
    """The four-level hierarchy in ``z = (x_0..x_N, u_0..u_{N-1})``."""
    A, B, C = lipm_matrices(T, h)
    nx = 3 * (N + 1)
    n = nx + N

    def xs(k):
        return slice(3 * k, 3 * k + 3)

    # level 1: initial state and dynamics
    E = np.zeros((3 + 3 * N, n))
    e = np.zeros(3 + 3 * N)
    E[0:3, xs(0)] = np.eye(3)
    e[0:3] = x_init
    for k in range(N):
        r = slice(3 + 3 * k, 6 + 3 * k)
        E[r, xs(k + 1)] = np.eye(3)
        E[r, xs(k)] = -A
        E[r, nx + k] = -B
    # level 2: ZMP in the support interval, k = 0..N-1
    lo, hi = support_intervals(N + 1, first_switch, ss, ds, step, half_foot)
    Z = np.zeros((N, n))
    for k in range(N):
        Z[k, xs(k)] = C
    # level 3: ZMP tracks the interval centre, CoM velocity the walking speed, k = 1..N
    Ztr = np.zeros((N, n))
    V = np.zeros((N, n))
    for j, k in enumerate(range(1, N + 1)):
        Ztr[j, xs(k)] = C
        V[j, 3 * k + 1] = 1.0
    centre = 0.5 * (lo[1:] + hi[1:])
    # level 4: input regularisation
    U = np.zeros((N, n))
    U[np.arange(N), nx + np.arange(N)] = reg
    return [
        Level(A_eq=E, b_eq=e, name="initial state and dynamics"),
        Level(A_in=Z, lb=lo[:N], ub=hi[:N], name="ZMP support"),
        Level(A_eq=np.vstack((Ztr, V)), b_eq=np.concatenate((centre, np.full(N, speed))),
              name="tracking"),
        Level(A_eq=U, b_eq=np.zeros(N), name="input regularisation"),
    ]


def instance(seed: int) -> list[Level]:
    """Instance ``seed`` (0..5) of the family: initial state, timings, height, speed."""
    rng = np.random.default_rng(1000 + int(seed))
    x_init = np.array([rng.uniform(-0.04, 0.04), rng.uniform(0.0, 0.4),
                       rng.uniform(-1.0, 1.0)])
    return lipm_hierarchy(
        x_init,
        T=float(rng.choice([0.1, 0.08, 0.12])),
        h=float(rng.uniform(0.7, 0.95)),
        first_switch=int(rng.integers(1, 6)),
        ss=int(rng.integers(4, 8)),
        ds=int(rng.integers(1, 3)),
        step=float(rng.uniform(0.15, 0.3)),
        half_foot=float(rng.uniform(0.04, 0.06)),
        speed=float(rng.uniform(0.2, 0.5)),
    )
