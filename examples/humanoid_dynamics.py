"""Hierarchy B (paper Table 3, section 5.3): whole-body dynamics with contact forces.

Talos (pinocchio's sample humanoid when example-robot-data is missing) stands on both
feet and holds a handle with its left hand; after ``--stretch-start`` ticks its right
hand reaches for a target up and to the right, out of reach, until the arm is stretched
into its singular posture. The unknowns of every tick are

* ``v``: the joint velocities after the tick (nv = 38 on Talos, rad/s and m/s),
* ``f``: contact forces at the 4 corners of each contact (both soles, the left hand's
  palm), 3 components in world axes each (36), in units of 100 N,

74 in all, as in the paper. The joint torques are substituted by the equations of motion

    tau = M(q) (v - v_now) / dt + h(q, v_now) - J_c(q)^T f - tau_ext

with the mass matrix ``M``, the nonlinear effects ``h`` and the corner Jacobians
``J_c`` computed by pinocchio at every tick and passed as *parameters* of the hierarchy
(built and compiled once). Levels:

1. the free-flyer rows of ``tau`` are zero (6 eq); actuated torques within their limits
   (32 ineq); joint angles and velocities within their limits: velocity dampers
   ``(lo - q) / T <= v <= (hi - q) / T`` clipped to the velocity limits, ``T = 0.1 s``
   (bounds on ``v``); unilateral contact forces ``f_z >= 0`` (bounds) inside linearised
   friction pyramids ``|f_x|, |f_y| <= mu f_z`` (48 ineq);
2. both feet and the left hand keep their placement after the tick,
   ``pose(integrate(q, v dt)) = pose_0`` (18 eq);
3. CoM after the tick, medial and lateral, inside the area of the feet (2 ineq), as a
   damper: it may close at most ``dt / 0.2 s`` of its distance to the border per tick;
4. right hand after the tick at ``p + dt v_des``, ``v_des`` towards the target (3 eq),
   with damped least squares rows ``0.05 dt v = 0`` (Chiaverini 1997; ``--hand-damping 0``
   for the paper's unregularised stretch);
5. joint velocity regularisation ``v = v_now - clip(v_now, -rho/2, rho/2)`` (38 eq): towards
   zero by at most half the trust radius ``rho`` per tick, a target level 0 lets it reach;
6. contact force regularisation ``f = f_nominal`` (36 eq): the least-norm forces on the
   feet alone that hold the robot at rest (the hand takes load only where it must).

Real-time S-HLSP: one HLSP per tick around the previous solution, trust region on level 0
with a fixed radius (the parameters change at every tick, so the ratio of actual to
predicted reduction compares two different problems and cannot steer the radius). The
state is advanced with the solved velocities, ``q <- integrate(q, v dt)``.

What to expect on Talos: the feet and the left hand stay within about 0.01 mm of their
placement throughout; the right shoulder's torque limit (arm_right_2_joint, 22.3 N m in
the URDF; gravity alone needs 27.6 N m with the arm straight and horizontal) cannot hold
the stretched arm near the horizontal, so the arm swings up with torques at their limits
for a few hundred ticks (the paper's "numerically unstable movement") before the hand
settles about 0.23 m from the target (the kinematic hierarchy A gets to 0.20 m).

Every tick is timed: pinocchio terms + linearisation ("evaluation") and the NIPM solve,
one BLAS thread. Prints a summary, writes JSON and PNGs like the paper's Figs. 4 and 6
(per-tick times, iterations, time per iteration, KKT norm; per level iterations,
remaining variables n_r and inactive rows m_inact) and the final posture.

    python examples/humanoid_dynamics.py [--steps 800] [--stretch-start 100]
        [--trust-radius 0.5] [--hand-damping 0.05] [--json out/humanoid_dynamics.json]
        [--out out] [--no-plot] [--cold] [--robot talos|sample] [--no-codegen]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Sequence  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import hlsp_model as hm  # noqa: E402
from hlsp_model.robot import frame_pose_task, regularisation_task  # noqa: E402
from common import json_path, parser, write_json  # noqa: E402
from humanoid_common import (Humanoid, TickLog, contact_corners, kkt_sentence,  # noqa: E402
                             load_humanoid, plot_levels, plot_postures, plot_solver_ticks,
                             pose_error, print_levels, right_hand_goal, support_box)
from solver import Level, Options, single_blas_thread, solve  # noqa: E402
from solver.sequential import Controller, TrustRegion, with_trust_region  # noqa: E402

BUDGET_MS = 6.0
FORCE_UNIT = 100.0   # N per unit of the force unknowns
TORQUE_UNIT = 100.0  # N m per unit of the torque rows


@dataclass(frozen=True)
class DynamicsConfig:
    """Constants of hierarchy B.

    Attributes
    ----------
    dt : float
        Control period (s).
    mu, mu_hand : float
        Friction coefficients of the soles and of the hand.
    damper_time : float
        Time constant of the joint-limit velocity dampers (s).
    com_damper_time : float
        Time constant of the damper keeping the CoM inside the feet area (s).
    com : {"area", "track"}
        Level 3: CoM x, y inside the feet area (hierarchy B) or the CoM at a reference
        in x, y, z (section 5.4).
    right_hand : bool
        Level 4, the right-hand stretch (left out in section 5.4).
    trust_radius : float
        Fixed radius of level 0 (rad/s for velocities, 100 N for forces, per tick).
    hand_damping : float
        Damped least squares on level 4 (Chiaverini 1997): rows ``dt hand_damping v = 0``
        next to the right-hand rows (m/s per rad/s); 0 leaves the stretch unregularised,
        as in the paper's section 5.3 (numerically unstable near the singularity).
    """

    dt: float = 0.01
    mu: float = 0.7
    mu_hand: float = 0.7
    damper_time: float = 0.1
    com_damper_time: float = 0.2
    com: str = "area"
    right_hand: bool = True
    trust_radius: float = 0.5
    hand_damping: float = 0.05


class WholeBodyController:
    """Hierarchy B for a humanoid, compiled once; pinocchio terms and one S-HLSP step per tick.

    Parameters
    ----------
    hum : Humanoid
    cfg : DynamicsConfig
    codegen : bool or "auto"
        Compile the stacked CasADi function to C (cached).
    method, options
        NIPM method and options.
    warm_start : bool
        Start every HLSP from the previous tick's active sets.
    """

    def __init__(self, hum: Humanoid, cfg: DynamicsConfig, codegen: bool | str = True,
                 method: str = "auto", options: Options | None = None,
                 warm_start: bool = True) -> None:
        self.hum, self.cfg = hum, cfg
        self.corners = contact_corners(hum, hum.q0)
        self.nc = len(self.corners)
        self.nf = 3 * self.nc
        model = hum.model
        self.nv, self.nq = model.nv, model.nq
        self.targets = {f: hum.placement(hum.q0, f) for f in hum.contact_frames}
        self.com_box = support_box(hum, hum.q0)
        self.prob = self._build().compile(codegen=codegen)
        self._levels: list[Level] = []
        self._params: dict = {}
        r = cfg.trust_radius
        self.ctrl = Controller(self._linearize, self.prob.integrate, self.prob.nx,
                               TrustRegion(radius=r, min_radius=r, max_radius=r),
                               method=method, options=options, warm_start=warm_start)
        self._frame_ids = {f: model.getFrameId(f) for f in hum.contact_frames}
        self._torso = model.getFrameId(hum.torso)
        self._rhand = model.getFrameId(hum.right_hand)
        self._jc = np.zeros((self.nf, self.nv))
        self.f_nominal = np.zeros(self.nf)          # (a parameter: needed to compute itself)
        self.f_nominal = self.nominal_forces(hum.q0)

    @property
    def level_names(self) -> list[str]:
        """Level 0 (trust region) and the hierarchy's levels."""
        return ["trust region"] + list(self.prob.level_names)

    # ------------------------------------------------------------------ the hierarchy
    def _build(self) -> hm.Hierarchy:
        hum, cfg, robot = self.hum, self.cfg, self.hum.robot
        nv, nf, dt = self.nv, self.nf, cfg.dt
        h = hm.Hierarchy()
        v = h.variable("v", nv)
        f = h.variable("f", nf)
        q = h.parameter("q", self.nq)
        v_now = h.parameter("v_now", nv)
        M = h.parameter("M", (nv, nv))
        nle = h.parameter("h", nv)
        Jc = h.parameter("Jc", (nf, nv))
        tau_ext = h.parameter("tau_ext", nv)

        tau = (ca.mtimes(M, v - v_now) / dt + nle - ca.mtimes(Jc.T, FORCE_UNIT * f)
               - tau_ext) / TORQUE_UNIT
        actuated = np.flatnonzero(np.isfinite(hum.effort_limit))
        free = np.flatnonzero(~np.isfinite(hum.effort_limit))
        limit = hum.effort_limit[actuated] / TORQUE_UNIT
        # joint angle and velocity limits as velocity dampers on 1-DoF joints
        idx, v_lo, v_hi = [], [], []
        lo_q, hi_q = robot.lower_position_limit, robot.upper_position_limit
        for joint in robot.joints[1:]:
            if joint is None or not joint.is_scalar:
                continue
            iq, iv = joint.idx_q, joint.idx_v
            vmax = hum.velocity_limit[iv]
            if not (np.isfinite(vmax) or np.isfinite(lo_q[iq]) or np.isfinite(hi_q[iq])):
                continue
            lo = ca.fmax((lo_q[iq] - q[iq]) / cfg.damper_time, -vmax)
            hi = ca.fmin((hi_q[iq] - q[iq]) / cfg.damper_time, vmax)
            # beyond a limit (after a push, say): no faster than vmax back, never lo > hi
            idx.append(iv)
            v_lo.append(ca.fmin(lo, vmax))
            v_hi.append(ca.fmax(hi, -vmax))
        friction = []
        for c, (frame, _) in enumerate(self.corners):
            mu = cfg.mu_hand if frame == hum.left_hand else cfg.mu
            fx, fy, fz = f[3 * c], f[3 * c + 1], f[3 * c + 2]
            friction.append(ca.vertcat(mu * fz - fx, mu * fz + fx, mu * fz - fy, mu * fz + fy) >= 0)
        h.add_level([tau[free.tolist()] == 0,
                     hm.bounded(-limit, tau[actuated.tolist()], limit),
                     hm.bounded(ca.vertcat(*v_lo), v[idx], ca.vertcat(*v_hi)),
                     f[2::3] >= 0] + friction,
                    name="dynamics and limits")

        q_next = robot.integrate(q, v * dt)
        h.add_level([frame_pose_task(robot, q_next, frame, self.targets[frame])
                     for frame in hum.contact_frames], name="feet and left hand")
        com = robot.com(q_next)
        if cfg.com == "area":
            # a damper as for the joints: the CoM may close a fraction dt / T of its distance
            # to the border per tick; a one-tick box (com_next in the area) is not enough,
            # the CoM can arrive at the border too fast to be stopped within the limits
            c_now = robot.com(q)[:2]
            lo, hi = (c_now + (ca.DM(b) - c_now) * (dt / cfg.com_damper_time) for b in self.com_box)
            h.add_level(hm.bounded(lo, com[:2], hi), name="CoM in support area")
        else:
            c_ref = h.parameter("com_ref", 3)
            h.add_level(com == c_ref, name="CoM")
        if cfg.right_hand:
            rh_ref = h.parameter("right_hand_ref", 3)
            rows = [robot.frame_position(q_next, hum.right_hand) == rh_ref]
            if cfg.hand_damping > 0:
                # the hand rows are positions after the tick: dt (J v - v_des) in m
                rows.append(regularisation_task(v, dt * cfg.hand_damping))
            h.add_level(rows, name="right hand")
        # v -> 0, but by at most half the trust radius per tick: a target the trust region
        # (an acceleration bound) lets the level reach, so that it does not push against it
        v_target = h.parameter("v_target", nv)
        h.add_level(v == v_target, name="velocity regularisation")
        f_target = h.parameter("f_target", nf)
        h.add_level(f == f_target, name="force regularisation")
        return h

    # ------------------------------------------------------------------ per tick
    def parameters(self, q: np.ndarray, v: np.ndarray, tau_ext: np.ndarray | None = None,
                   **refs: np.ndarray) -> dict:
        """The hierarchy's parameters at the state ``(q, v)``: pinocchio's M, h and J_c."""
        model, data = self.hum.model, self.hum.data
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T   # symmetric whichever triangle pinocchio filled
        nle = pin.nonLinearEffects(model, data, q, v)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        jc = self._jc
        c = 0
        for frame, offset in self.corners:
            fid = self._frame_ids[frame]
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            lever = data.oMf[fid].rotation @ offset
            # velocity of the corner: v_frame + w x lever
            jc[3 * c:3 * c + 3] = J[:3] - pin.skew(lever) @ J[3:]
            c += 1
        brake = 0.5 * self.cfg.trust_radius
        params = {"q": q, "v_now": v, "M": M, "h": nle, "Jc": jc,
                  "tau_ext": np.zeros(self.nv) if tau_ext is None else tau_ext,
                  "v_target": v - np.clip(v, -brake, brake), "f_target": self.f_nominal}
        params.update(refs)
        return params

    def frame_position(self, frame_id: int) -> np.ndarray:
        """World position of a frame after :meth:`parameters` (the placements are current)."""
        return self.hum.data.oMf[frame_id].translation.copy()

    def push_torque(self, force: np.ndarray) -> np.ndarray:
        """Generalised force ``J^T F`` of a world force (N) at the torso frame's origin.

        Call after :meth:`parameters` (which updates the Jacobians).
        """
        model, data = self.hum.model, self.hum.data
        J = pin.getFrameJacobian(model, data, self._torso, pin.LOCAL_WORLD_ALIGNED)
        return J[:3].T @ force

    def nominal_forces(self, q: np.ndarray) -> np.ndarray:
        """Least-norm corner forces on the feet alone holding the robot at rest at ``q`` (100 N)."""
        params = self.parameters(q, np.zeros(self.nv))
        free = ~np.isfinite(self.hum.effort_limit)
        feet = np.array([frame != self.hum.left_hand for frame, _ in self.corners]).repeat(3)
        F = np.zeros(self.nf)
        F[feet] = np.linalg.lstsq(params["Jc"][feet][:, free].T, params["h"][free], rcond=None)[0]
        return F / FORCE_UNIT

    def initial_unknowns(self, q: np.ndarray, **refs: np.ndarray) -> np.ndarray:
        """``(v, f)`` to start from at rest at ``q``: ``v = 0`` and the forces of hierarchy B.

        The nominal forces are refined by solving the hierarchy without a trust region, so
        that the first tick starts from forces that respect every limit.
        """
        params = self.parameters(q, np.zeros(self.nv), **refs)
        u = np.concatenate((np.zeros(self.nv), self.f_nominal))
        for _ in range(2):
            u = u + solve(self.prob.linearize(u, params), options=self.ctrl.options).x
        u[:self.nv] = 0.0
        return u

    def torques(self, params: dict, u: np.ndarray) -> np.ndarray:
        """Joint torques (N m) of the solution ``u = (v, f)`` by the equations of motion."""
        v, f = u[:self.nv], u[self.nv:]
        return (params["M"] @ (v - params["v_now"]) / self.cfg.dt + params["h"]
                - params["Jc"].T @ (FORCE_UNIT * f) - params["tau_ext"])

    def torque_saturation(self, params: dict, u: np.ndarray) -> tuple[int, float]:
        """Actuated torques at their limit (within 0.1 %) and the largest excess (N m)."""
        tau = self.torques(params, u)
        act = np.isfinite(self.hum.effort_limit)
        lim = self.hum.effort_limit[act]
        mag = np.abs(tau[act])
        return int(np.sum(mag >= 0.999 * lim)), float(np.max(mag - lim, initial=0.0))

    def _linearize(self, u: np.ndarray) -> Sequence[Level]:
        # packed (solver.packed.PackedLevels, a sequence of the same levels): the tick's
        # solve is then one compiled call (solver.core.solve_packed_tick)
        self._levels = self.prob.linearize_packed(u, self._params)
        return self._levels

    def step(self, u: np.ndarray, params: dict) -> np.ndarray:
        """One S-HLSP step from ``u = (v, f)`` with ``params``; returns the next ``(v, f)``."""
        self._params = params
        return self.ctrl.step(u)

    def warm_up(self, u: np.ndarray, params: dict) -> float:
        """One tick at ``u`` that the controller forgets (its one-off costs paid before the
        loop: see ``solver.sequential.Controller.warm_up``); returns its wall time (s)."""
        saved = self._params, self._levels
        self._params = params
        try:
            return self.ctrl.warm_up(u)
        finally:
            self._params, self._levels = saved

    def solved_hlsp(self) -> list[Level]:
        """The HLSP of the last step as the solver saw it (trust region merged in)."""
        return with_trust_region(self._levels, self.prob.nx, self.ctrl.last.radius)


def contact_errors(hum: Humanoid, q: np.ndarray, targets: dict) -> tuple[float, float]:
    """Worst position (m) and orientation (rad) error of the contacts at ``q``."""
    errs = [pose_error(hum, q, f, targets[f]) for f in hum.contact_frames]
    return max(e[0] for e in errs), max(e[1] for e in errs)


def main(argv=None) -> int:
    ap = parser(__doc__, "humanoid_dynamics", steps=800)
    ap.add_argument("--stretch-start", type=int, default=100,
                    help="tick at which the right hand starts reaching")
    ap.add_argument("--dt", type=float, default=0.01, help="control period (s)")
    ap.add_argument("--trust-radius", type=float, default=0.5,
                    help="fixed trust radius (rad/s and 100 N per tick); 'inf' for none")
    ap.add_argument("--hand-speed", type=float, default=0.3,
                    help="largest right-hand speed asked for (m/s)")
    ap.add_argument("--hand-damping", type=float, default=0.05,
                    help="damped least squares on the right-hand level (m/s per rad/s; 0: none)")
    ap.add_argument("--method", default="auto", choices=["auto", "nf", "ls"])
    ap.add_argument("--no-polish", action="store_true",
                    help="the paper's IPM without the active-set refinement")
    ap.add_argument("--no-retime", action="store_true",
                    help="skip re-timing every other tick's HLSP offline (best of 5)")
    ap.add_argument("--robot", default="talos", choices=["talos", "sample"])
    ap.add_argument("--no-codegen", action="store_true", help="CasADi SX virtual machine, no C")
    args = ap.parse_args(argv)

    hum = load_humanoid(args.robot)
    print(f"robot: {hum.note}; nq = {hum.robot.nq}, nv = {hum.robot.nv}, mass "
          f"{hum.robot.mass:.1f} kg")
    cfg = DynamicsConfig(dt=args.dt, trust_radius=args.trust_radius,
                         hand_damping=args.hand_damping)
    t0 = time.perf_counter()
    wb = WholeBodyController(hum, cfg, codegen=False if args.no_codegen else True,
                             method=args.method, options=Options(polish=not args.no_polish),
                             warm_start=not args.cold)
    prob, cg = wb.prob, wb.prob.codegen
    print(f"hierarchy B: {prob}; built in {time.perf_counter() - t0:.2f} s "
          + (f"(C code {'from the cache' if cg.cache_hit else f'compiled in {cg.compile_time:.1f} s'})"
             if cg is not None else "(SX virtual machine)"))
    run = simulate_stretch(wb, args.steps, args.stretch_start, args.hand_speed,
                           retime_every=0 if args.no_retime else 2)
    log, q, goal = run["log"], run["q"], run["goal"]

    names = wb.level_names
    s = log.summary(names)
    n_vars = prob.nx
    print(f"\n{args.steps} ticks of {cfg.dt * 1e3:g} ms, {n_vars} unknowns ({wb.nv} velocities, "
          f"{wb.nf} forces), trust radius {cfg.trust_radius}; the right hand reaches from "
          f"tick {args.stretch_start}")
    print(f"step (pinocchio + evaluation + solve): median {s['median_step_ms']:.3f} ms, max "
          f"{s['max_step_ms']:.3f} ms, 95th percentile {s['p95_step_ms']:.3f} ms "
          f"(budget {BUDGET_MS:g} ms: {'met' if s['median_step_ms'] <= BUDGET_MS else 'NOT met'})")
    print(f"  pinocchio terms median {1e3 * np.median(run['t_pin']):.3f} ms; evaluation "
          f"(pinocchio + linearise) median {s['median_eval_ms']:.3f} ms; NIPM solve median "
          f"{s['median_solve_ms']:.3f} ms (max {s['max_solve_ms']:.2f} ms)")
    if "retimed_median_step_ms" in s:
        print(f"  re-timed offline, best of 5 ({s['retimed_ticks']} ticks, the same HLSPs and warm "
              f"starts, the machine's noise removed): step median {s['retimed_median_step_ms']:.3f} "
              f"ms (solve {s['retimed_median_solve_ms']:.3f} ms), max "
              f"{s['retimed_max_step_ms']:.3f} ms (budget {BUDGET_MS:g} ms: "
              f"{'met' if s['retimed_median_step_ms'] <= BUDGET_MS else 'NOT met'})")
    print(f"  NIPM iterations per tick: median {s['median_iterations']:.0f}, max "
          f"{s['max_iterations']}; {s['ticks_without_iterations']} ticks solved without a Newton "
          f"iteration; {s['median_ms_per_iteration']:.3f} ms per iteration where it iterated")
    print(f"  {kkt_sentence(s, names, wb.ctrl.options.max_iter)}")
    lvl_f = np.sqrt(np.asarray(log.level_f))
    print("per level (residual: largest over all ticks of the solved HLSP):")
    print_levels(names, s, list(lvl_f.max(axis=0)), "max residual")
    print(f"n_r per level (median): {np.median(np.asarray(log.level_remaining), axis=0).astype(int).tolist()}")
    ce = run["contact_err"]
    print(f"feet and left hand (pinocchio, after every tick): position error median "
          f"{1e3 * np.median(ce[:, 0]):.2e} mm, worst {1e3 * ce[:, 0].max():.2e} mm (tick "
          f"{int(np.argmax(ce[:, 0]))}); orientation worst {ce[:, 1].max():.2e} rad")
    print(f"right hand to the target: {run['hand_dist'][0]:.3f} m at the start, "
          f"{run['hand_dist'][-1]:.4f} m at the end (closest {run['hand_dist'].min():.4f} m)")
    print(f"largest joint speed {run['v_max'].max():.2f} rad/s; a torque at its limit in "
          f"{int(np.sum(run['saturated'] > 0))} of {args.steps} ticks (largest excess "
          f"{run['excess'].max():.2g} N m)")

    final_res = {name: float(x) for name, x in zip(names[1:], lvl_f[-1, 1:])}
    data = {
        "robot": hum.name, "robot_note": hum.note, "nv": wb.nv, "n_variables": n_vars,
        "levels": list(prob.level_names), "steps": args.steps, "dt": cfg.dt,
        "backend": prob.backend, "trust_radius": cfg.trust_radius,
        "polish": not args.no_polish, "warm_start": not (args.cold or args.no_polish),
        **{k: s[k] for k in ("median_step_ms", "max_step_ms", "p95_step_ms", "median_eval_ms",
                             "max_eval_ms", "median_solve_ms", "max_solve_ms",
                             "median_iterations", "max_iterations", "median_ms_per_iteration",
                             "max_kkt_norm", "max_kkt_norm_tick", "max_kkt_norm_level",
                             "ticks_at_iteration_cap", "ticks_without_iterations",
                             "capped_levels", "capped_max_kkt_norm", "capped_ticks")},
        "median_pinocchio_ms": 1e3 * float(np.median(run["t_pin"])),
        **{k: s[k] for k in ("retimed_ticks", "retimed_median_solve_ms", "retimed_median_step_ms",
                             "retimed_max_step_ms") if k in s},
        "budget_ms": BUDGET_MS, "budget_met": s["median_step_ms"] <= BUDGET_MS,
        "median_level_ms": dict(zip(names, s["median_level_ms"])),
        "median_level_iterations": dict(zip(names, s["median_level_iterations"])),
        "median_remaining_variables": dict(zip(names, np.median(
            np.asarray(log.level_remaining), axis=0).tolist())),
        "final_level_residuals": final_res,
        "max_level_residuals": dict(zip(names[1:], lvl_f.max(axis=0)[1:].tolist())),
        "max_contact_position_error_m": float(run["contact_err"][:, 0].max()),
        "median_contact_position_error_m": float(np.median(run["contact_err"][:, 0])),
        "max_contact_orientation_error_rad": float(run["contact_err"][:, 1].max()),
        "right_hand_distance_start_m": float(run["hand_dist"][0]),
        "right_hand_distance_final_m": float(run["hand_dist"][-1]),
        "per_tick": {"step_ms": 1e3 * np.asarray(log.step), "iterations": log.iterations},
    }
    print(f"wrote {write_json(json_path(args), data)}")
    if not args.no_plot:
        out = Path(args.out)
        marks = [(args.stretch_start, "stretch")]
        for p in (plot_solver_ticks(out / "humanoid_dynamics_ticks.png", log,
                                    f"hierarchy B on {hum.name}: {n_vars} unknowns, real time",
                                    budget_ms=BUDGET_MS, marks=marks),
                  plot_levels(out / "humanoid_dynamics_levels.png", log, names,
                              f"hierarchy B on {hum.name}: NIPM per level"),
                  plot_postures(out / "humanoid_dynamics_posture.png", hum, hum.q0, q,
                                f"hierarchy B: posture after {args.steps} ticks (right hand "
                                f"{run['hand_dist'][-1]:.3f} m from the target)", goal=goal)):
            if p is not None:
                print(f"wrote {p}")
    return 0 if run["finite"] and run["contact_err"][:, 0].max() < 1e-3 else 1


def simulate_stretch(wb: WholeBodyController, steps: int, stretch_start: int,
                     hand_speed: float, gain: float = 2.0, retime_every: int = 0) -> dict:
    """Run hierarchy B for ``steps`` ticks; the right hand reaches from ``stretch_start``.

    ``retime_every``: re-time the HLSP of every so many ticks offline (best of 5) after
    the run (0: none)."""
    hum, cfg = wb.hum, wb.cfg
    nv, dt = wb.nv, cfg.dt
    q = hum.q0.copy()
    v = np.zeros(nv)
    goal = right_hand_goal(hum, q)
    hold = hum.placement(q, hum.right_hand).translation
    u = wb.initial_unknowns(q, right_hand_ref=hold)
    log = TickLog()
    t_pin = np.zeros(steps)
    contact_err = np.zeros((steps, 2))
    hand_dist = np.zeros(steps + 1)
    hand_dist[0] = np.linalg.norm(hold - goal)
    v_max = np.zeros(steps)
    saturated = np.zeros(steps)
    excess = np.zeros(steps)
    finite = True
    with single_blas_thread():
        wb.warm_up(u, wb.parameters(q, v, right_hand_ref=hold))  # not a tick: forgotten
        for k in range(steps):
            t_start = time.perf_counter()
            params = wb.parameters(q, v)
            p_hand = wb.frame_position(wb._rhand)
            aim = goal if k >= stretch_start else hold
            v_des = gain * (aim - p_hand)
            speed = np.linalg.norm(v_des)
            if speed > hand_speed:
                v_des *= hand_speed / speed
            params["right_hand_ref"] = p_hand + dt * v_des
            t_pin[k] = time.perf_counter() - t_start
            u_next = wb.step(u, params)
            t_step = time.perf_counter() - t_start
            last = wb.ctrl.last
            hlsp = wb.solved_hlsp()
            log.add(t_step, t_pin[k] + last.eval_time, last.solve_time, last.hlsp, hlsp)
            if retime_every and k % retime_every == 0:
                log.keep(hlsp, last.warm_start)
            if not np.all(np.isfinite(u_next)):
                print(f"tick {k}: the solution is not finite")
                finite = False
                break
            saturated[k], excess[k] = wb.torque_saturation(params, u_next)
            u = u_next
            v = u[:nv].copy()
            q = pin.integrate(hum.model, q, v * dt)
            contact_err[k] = contact_errors(hum, q, wb.targets)
            hand_dist[k + 1] = np.linalg.norm(hum.placement(q, hum.right_hand).translation - goal)
            v_max[k] = np.abs(v[6:]).max()
        if retime_every:
            log.retime(wb.prob.nx, wb.ctrl.options, wb.ctrl.method)
    return {"log": log, "q": q, "goal": goal, "t_pin": t_pin, "contact_err": contact_err,
            "hand_dist": hand_dist, "v_max": v_max, "saturated": saturated, "excess": excess,
            "finite": finite}


if __name__ == "__main__":
    sys.exit(main())
