"""Shared parts of the humanoid examples (paper section 5): robot, contacts, statistics, plots.

Used by ``humanoid_stretch.py`` (hierarchy A), ``humanoid_dynamics.py`` (hierarchy B)
and ``push_recovery.py`` (section 5.4). Nothing here solves anything:

* :func:`load_humanoid`: Talos from example-robot-data (``half_sitting``), or
  pinocchio's sample humanoid when example-robot-data is missing, with the frames the
  scenarios use (soles, grippers, torso), sole sizes, symmetric velocity limits and
  effort limits;
* :func:`contact_corners`: the corners of the contact patches (feet, left hand), as
  offsets in their frames;
* :func:`support_box`: the medial/lateral extent of the feet (the CoM task of level 3);
* :class:`TickLog`: per-tick timings, iterations and KKT norms (levels stopped at the
  iteration cap kept apart), and their summary; :func:`kkt_sentence` says it in words;
* plots: :func:`plot_solver_ticks` (paper Figs. 3 and 4), :func:`plot_levels` (Fig. 6),
  :func:`plot_postures` (the robot's links and joints, back and side views, Fig. 2);
  the command line, JSON and figure helpers come from ``common.py``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from common import (SOLVER_COLORS, legend_outside, level_color, pyplot, save,  # noqa: F401
                    write_json)
from hlsp_model.robot import Robot, RobotModelNotFoundError, sample_humanoid, talos
from solver import Level, Result, solve


@dataclass
class Humanoid:
    """A humanoid and the frames of the paper's scenarios.

    Attributes
    ----------
    robot : Robot
        Symbolic kinematics (``robot.model`` is the pinocchio model).
    name : str
        ``"talos"`` or ``"sample_humanoid"``.
    note : str
        What was loaded, for the printed summary (says so when it is the fallback).
    q0 : numpy.ndarray, shape (nq,)
        Start configuration, feet on the ground plane ``z = ground``.
    left_foot, right_foot, left_hand, right_hand, torso : str
        Frame names.
    sole_half : tuple of float
        Half length and half width of a sole (m), for contact corners and the CoM area.
    hand_half : float
        Half size of the square contact patch of the left hand (m).
    velocity_limit : numpy.ndarray, shape (nv,)
        Symmetric joint velocity limits (rad/s), ``inf`` on the free flyer.
    effort_limit : numpy.ndarray, shape (nv,)
        Joint torque limits (N m), ``inf`` on the free flyer.
    size : float
        Height of the head above the soles at ``q0`` (m): scale of the targets.
    """

    robot: Robot
    name: str
    note: str
    q0: np.ndarray
    left_foot: str
    right_foot: str
    left_hand: str
    right_hand: str
    torso: str
    sole_half: tuple[float, float]
    hand_half: float
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    size: float
    data: pin.Data = field(repr=False, default=None)

    @property
    def model(self) -> pin.Model:
        return self.robot.model

    @property
    def fallback(self) -> bool:
        return self.name != "talos"

    @property
    def contact_frames(self) -> tuple[str, str, str]:
        """The frames held in place on level 2: both feet and the left hand."""
        return (self.left_foot, self.right_foot, self.left_hand)

    def placement(self, q: np.ndarray, frame: str) -> pin.SE3:
        """World placement of a frame at ``q`` (pinocchio, numeric; a copy)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.model.getFrameId(frame)].copy()

    def com(self, q: np.ndarray) -> np.ndarray:
        return np.array(pin.centerOfMass(self.model, self.data, q))


def _symmetric(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``min(|lower|, |upper|)`` per entry (``inf`` where there is no limit): the symmetric
    velocity bound the dampers of these scenarios use."""
    return np.minimum(np.abs(lower), np.abs(upper))


def load_humanoid(prefer: str = "talos") -> Humanoid:
    """Talos (``half_sitting``) when example-robot-data is installed, else the sample humanoid.

    Parameters
    ----------
    prefer : {"talos", "sample"}
        ``"sample"`` forces pinocchio's sample humanoid.
    """
    robot = None
    if prefer == "talos":
        try:
            robot = talos()
            note = "Talos (example-robot-data), half-sitting posture"
        except RobotModelNotFoundError as exc:
            note = (f"example-robot-data not installed ({exc.__class__.__name__}): FALLBACK to "
                    "pinocchio's sample humanoid (pip install example-robot-data for Talos)")
    else:
        note = "pinocchio's sample humanoid (--robot sample)"
    if robot is not None:
        hum = dict(name="talos", q0=robot.reference_configurations["half_sitting"].copy(),
                   left_foot="left_sole_link", right_foot="right_sole_link",
                   left_hand="gripper_left_base_link", right_hand="gripper_right_base_link",
                   torso="torso_2_link", sole_half=(0.10, 0.065), hand_half=0.03)
    else:
        robot = sample_humanoid()
        q0 = robot.neutral.copy()
        hum = dict(name="sample_humanoid", q0=q0, left_foot="lleg_effector_body",
                   right_foot="rleg_effector_body", left_hand="larm_effector_body",
                   right_hand="rarm_effector_body", torso="chest2_body", sole_half=(0.12, 0.07),
                   hand_half=0.03)
    model = robot.model
    effort = np.abs(np.array(model.effortLimit, dtype=float))
    effort[effort >= 1e300] = np.inf
    vel = _symmetric(robot.lower_velocity_limit, robot.upper_velocity_limit)
    # the free flyer has no actuator and no velocity limit
    root = robot.joints[1]
    if root is not None and root.nv == 6:
        effort[:6] = np.inf
        vel[:6] = np.inf
    out = Humanoid(robot=robot, note=note, effort_limit=effort, velocity_limit=vel, size=1.0,
                   data=model.createData(), **hum)
    # put the soles on z = 0 and measure the robot
    sole_z = out.placement(out.q0, out.left_foot).translation[2]
    if robot.joints[1] is not None and robot.joints[1].nv == 6:
        out.q0[2] -= sole_z
    head = max(out.data.oMi[i].translation[2] for i in range(1, model.njoints))
    pin.framesForwardKinematics(model, out.data, out.q0)
    out.size = float(max(head - sole_z, 0.5))
    return out


def contact_corners(hum: Humanoid, q: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Corners of the contact patches as ``(frame, offset in the frame)``, 4 per contact.

    The patches are rectangles in the world's horizontal plane at ``q``, centred on the
    frame origin: the soles on the ground, and the left hand's palm on a handle (it can
    press down on it, with friction sideways). Order: left foot, right foot, left hand;
    per contact (+x +y), (+x -y), (-x +y), (-x -y) in world axes.
    """
    out = []
    for frame in hum.contact_frames:
        hx, hy = hum.sole_half if frame != hum.left_hand else (hum.hand_half, hum.hand_half)
        R = hum.placement(q, frame).rotation
        for sx in (1.0, -1.0):
            for sy in (1.0, -1.0):
                out.append((frame, R.T @ np.array([sx * hx, sy * hy, 0.0])))
    return out


def support_box(hum: Humanoid, q: np.ndarray, margin: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Medial/lateral (x, y) extent of both soles at ``q``, shrunk by ``margin`` (m)."""
    pts = []
    for frame in (hum.left_foot, hum.right_foot):
        M = hum.placement(q, frame)
        for sx in (1.0, -1.0):
            for sy in (1.0, -1.0):
                pts.append(M.translation + np.array([sx * hum.sole_half[0], sy * hum.sole_half[1], 0]))
    pts = np.array(pts)[:, :2]
    return pts.min(axis=0) + margin, pts.max(axis=0) - margin


def right_hand_goal(hum: Humanoid, q: np.ndarray) -> np.ndarray:
    """An out-of-reach target up and to the right of the right hand (m)."""
    p = hum.placement(q, hum.right_hand).translation
    return p + hum.size * np.array([0.25, -0.55, 0.55])


def pose_error(hum: Humanoid, q: np.ndarray, frame: str, target: pin.SE3) -> tuple[float, float]:
    """Position (m) and orientation (rad) error of a frame at ``q`` with respect to ``target``."""
    M = hum.placement(q, frame)
    dp = float(np.linalg.norm(M.translation - target.translation))
    dr = float(np.linalg.norm(pin.log3(target.rotation.T @ M.rotation)))
    return dp, dr


# ---------------------------------------------------------------------- per-tick log
@dataclass
class TickLog:
    """Per control tick: wall times (s), NIPM iterations, KKT norms, per-level data.

    ``kkt_max`` is the largest projected KKT norm over the levels that iterated *and
    converged*; a level stopped at the iteration cap goes to ``capped`` instead, as
    ``(level, kkt_norm)``: its KKT norm is that of its last interior-point iterate, whose
    multipliers may have grown without bound (seen: 1.8e+19), and measures nothing of the
    answer of the levels above it.
    """

    step: list = field(default_factory=list)
    eval: list = field(default_factory=list)
    solve: list = field(default_factory=list)
    iterations: list = field(default_factory=list)
    kkt_max: list = field(default_factory=list)
    kkt_level: list = field(default_factory=list)  # the level of kkt_max (-1: none iterated)
    capped: list = field(default_factory=list)    # per tick: [(level, kkt_norm)] at the cap
    level_iterations: list = field(default_factory=list)
    level_time: list = field(default_factory=list)
    level_remaining: list = field(default_factory=list)
    level_inactive: list = field(default_factory=list)
    level_f: list = field(default_factory=list)
    status: list = field(default_factory=list)
    kept: dict = field(default_factory=dict)      # tick -> (HLSP, warm start), for re-timing
    retimed: np.ndarray | None = None             # best-of solve times (s), NaN if not kept

    def add(self, step: float, eval_time: float, solve_time: float, res: Result,
            levels: Sequence[Level] | None = None) -> None:
        """Record one tick: wall times (s) and the HLSP result ``res``.

        ``levels``: the HLSP that was solved (trust region included), for ``m_inact``.
        """
        self.step.append(step)
        self.eval.append(eval_time)
        self.solve.append(solve_time)
        self.iterations.append(res.iterations)
        ok = [(lr.kkt_norm, k) for k, lr in enumerate(res.levels)
              if lr.iterations and lr.status != "max_iter"]
        kkt, level = max(ok, default=(0.0, -1))
        self.kkt_max.append(kkt)
        self.kkt_level.append(level)
        self.capped.append([(k, float(lr.kkt_norm)) for k, lr in enumerate(res.levels)
                            if lr.status == "max_iter"])
        self.level_iterations.append([lr.iterations for lr in res.levels])
        self.level_time.append([lr.time for lr in res.levels])
        self.level_remaining.append([lr.n_remaining for lr in res.levels])
        self.level_f.append([lr.f for lr in res.levels])
        self.status.append(res.status)
        if levels is not None:
            self.level_inactive.append(inactive_counts(levels, res))

    def keep(self, levels: Sequence[Level], warm_start=None) -> None:
        """Keep the last tick's HLSP (and the warm start it was given) for :meth:`retime`."""
        self.kept[len(self.step) - 1] = (levels, warm_start)

    def retime(self, n: int, options=None, method: str = "auto", repeat: int = 5) -> np.ndarray:
        """Solve every kept HLSP ``repeat`` times and keep the best time (s) per tick.

        Single-shot times on a shared machine carry its noise (seen here: the same
        300 ticks' median moving by 25 % from run to run); the best of a few repeats
        of the same work does not.
        """
        out = np.full(len(self.step), np.nan)
        for k, (levels, ws) in self.kept.items():
            out[k] = best_of(lambda: solve(levels, method=method, options=options, n=n,
                                           warm_start=ws), repeat)
        self.retimed = out
        return out

    def summary(self, names: Sequence[str] | None = None) -> dict:
        """Medians and maxima in ms (the JSON keys of the issue).

        ``names``: level names (level 0 first) for ``capped_levels``.
        """
        ms = lambda xs: 1e3 * np.asarray(xs)  # noqa: E731
        it = np.asarray(self.iterations)
        lt = ms(self.level_time)
        li = np.asarray(self.level_iterations)
        return {
            "median_step_ms": float(np.median(ms(self.step))),
            "max_step_ms": float(np.max(ms(self.step))),
            "p95_step_ms": float(np.percentile(ms(self.step), 95)),
            "median_eval_ms": float(np.median(ms(self.eval))),
            "max_eval_ms": float(np.max(ms(self.eval))),
            "median_solve_ms": float(np.median(ms(self.solve))),
            "max_solve_ms": float(np.max(ms(self.solve))),
            "median_iterations": float(np.median(it)),
            "max_iterations": int(it.max()),
            # over the ticks that iterated (warm-started ticks often need no iteration)
            "median_ms_per_iteration": (float(np.median(ms(self.solve)[it > 0] / it[it > 0]))
                                        if np.any(it > 0) else float("nan")),
            "ticks_without_iterations": int(np.sum(it == 0)),
            # over the levels that converged; capped levels below
            "max_kkt_norm": float(np.max(self.kkt_max)),
            "max_kkt_norm_tick": int(np.argmax(self.kkt_max)),
            "max_kkt_norm_level": int(self.kkt_level[int(np.argmax(self.kkt_max))]),
            "ticks_at_iteration_cap": int(sum(s != "solved" for s in self.status)),
            **self._capped_summary(names),
            "median_level_ms": [float(x) for x in np.median(lt, axis=0)],
            "median_level_iterations": [float(x) for x in np.median(li, axis=0)],
            "max_level_iterations": [int(x) for x in li.max(axis=0)],
            **self._retimed_summary(),
        }

    def _capped_summary(self, names: Sequence[str] | None) -> dict:
        """Levels stopped at the iteration cap: ticks, count per level, their KKT norms."""
        per_level: dict[int, int] = {}
        kkts = []
        for capped in self.capped:
            for k, kkt in capped:
                per_level[k] = per_level.get(k, 0) + 1
                kkts.append(kkt)
        return {"capped_ticks": [t for t, c in enumerate(self.capped) if c],
                "capped_level_counts": {int(k): n for k, n in sorted(per_level.items())},
                "capped_levels": {(names[k] if names and k < len(names) else f"level {k}"): n
                                  for k, n in sorted(per_level.items())},
                "capped_max_kkt_norm": float(max(kkts)) if kkts else None}

    def _retimed_summary(self) -> dict:
        if self.retimed is None or not np.isfinite(self.retimed).any():
            return {}
        ok = np.isfinite(self.retimed)
        solve_ms = 1e3 * self.retimed[ok]
        # the step with its solve replaced by the best repeat (evaluation as measured)
        step_ms = 1e3 * (np.asarray(self.step)[ok] - np.asarray(self.solve)[ok]) + solve_ms
        return {"retimed_ticks": int(ok.sum()),
                "retimed_median_solve_ms": float(np.median(solve_ms)),
                "retimed_median_step_ms": float(np.median(step_ms)),
                "retimed_max_step_ms": float(np.max(step_ms))}


def best_of(fn, repeat: int = 5) -> float:
    """Best wall time (s) of ``repeat`` calls of ``fn``."""
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def kkt_sentence(summary: dict, names: Sequence[str], cap: int = 20) -> str:
    """The KKT norms of a run in words: converged levels, then the levels at the cap.

    ``names``: level names as in the solved HLSP (level 0 first).
    """
    text = f"max KKT norm {summary['max_kkt_norm']:.1e} over the levels that converged"
    level = summary.get("max_kkt_norm_level", -1)
    if level >= 0:
        text += (f" (tick {summary['max_kkt_norm_tick']}, "
                 f"{names[level] if level < len(names) else f'level {level}'})")
    counts = summary.get("capped_level_counts") or {}
    if not counts:
        return text + "; no level stopped at the iteration cap"
    ticks = summary["ticks_at_iteration_cap"]
    which = ", ".join(f"{names[k] if k < len(names) else f'level {k}'} in {n}"
                      for k, n in counts.items())
    return (text + f"; a level stopped at the cap of {cap} Newton iterations in {ticks} "
            f"tick{'s' if ticks != 1 else ''} ({which}): it keeps the optima of the levels "
            f"above, and its KKT norm, up to {summary['capped_max_kkt_norm']:.1e}, is that of "
            f"its last interior-point iterate (multipliers growing without bound), not an "
            f"error of the answer")


def inactive_counts(levels: Sequence[Level], res: Result) -> list[int]:
    """Inequality rows of higher levels carried as inactive constraints into each level.

    The paper's ``m_inact`` (Fig. 6), derived from the per-level results: one-sided
    inequality rows and finite bounds of levels ``0..k-1`` (bounds on the same variable
    and side merged, as the solver does), minus the rows that joined an active set (the
    level's violated rows and the virtual-level activations). Rows that the active set
    fixes completely (dropped by the solver) are not subtracted, so this is an upper
    bound.
    """
    counts, carried = [], 0
    bound_sides: set[tuple[int, int]] = set()
    for lvl, lr in zip(levels, res.levels):
        counts.append(carried)
        rows = 0
        if lvl.A_in is not None and len(lvl.A_in):
            lb, ub = np.asarray(lvl.lb, float), np.asarray(lvl.ub, float)
            twin = lb == ub
            rows += int(np.sum(np.isfinite(lb) & ~twin) + np.sum(np.isfinite(ub) & ~twin))
        if lvl.x_lb is not None:
            lb, ub = np.asarray(lvl.x_lb, float), np.asarray(lvl.x_ub, float)
            for side, vals in ((0, lb), (1, ub)):
                for i in np.flatnonzero(np.isfinite(vals) & (lb != ub)):
                    if (int(i), side) not in bound_sides:
                        bound_sides.add((int(i), side))
                        rows += 1
        carried += rows - len(lr.active_in) - len(lr.active_bounds) - lr.n_virtual
        carried = max(carried, 0)
    return counts


def level_objectives(levels: Sequence[Level], x: np.ndarray) -> np.ndarray:
    """Objective ``f_k`` of every level at ``x`` (equalities, inequalities and bounds)."""
    out = np.zeros(len(levels))
    for k, lvl in enumerate(levels):
        f = 0.0
        if lvl.A_eq is not None and len(lvl.A_eq):
            r = np.asarray(lvl.A_eq) @ x - lvl.b_eq
            f += float(r @ r)
        sides = []
        if lvl.A_in is not None and len(lvl.A_in):
            sides.append((np.asarray(lvl.A_in) @ x, lvl.lb, lvl.ub))
        if lvl.x_lb is not None:
            sides.append((x, lvl.x_lb, lvl.x_ub))
        for val, lo, up in sides:
            d = np.where(val > up, val - up, np.where(val < lo, val - lo, 0.0))
            f += float(d @ d)
        out[k] = f
    return out


def print_levels(names: Sequence[str], summary: dict, residuals: Sequence[float] | None = None,
                 residual_label: str = "final residual") -> None:
    """Per level: median time, median/max NIPM iterations (and a residual column)."""
    head = f"  {'level':28s} {'median ms':>9s} {'it med':>6s} {'it max':>6s}"
    if residuals is not None:
        head += f" {residual_label:>15s}"
    print(head)
    for k, name in enumerate(names):
        line = (f"  {name:28s} {summary['median_level_ms'][k]:9.3f} "
                f"{summary['median_level_iterations'][k]:6.1f} {summary['max_level_iterations'][k]:6d}")
        if residuals is not None:
            line += f" {residuals[k]:15.3e}" if k < len(residuals) else ""
        print(line)


# ---------------------------------------------------------------------- plots
def plot_solver_ticks(path: Path, log: TickLog, title: str, budget_ms: float | None = None,
                      marks: Sequence[tuple[int, str]] = ()) -> Path | None:
    """Paper Figs. 3/4: per tick the times, NIPM iterations, time per iteration, max KKT norm.

    The KKT panel shows the levels that converged; ticks where a level stopped at the
    iteration cap are marked on it (their KKT norms are those of a stalled iterate).
    """
    plt = pyplot()
    if plt is None:
        return None
    c = SOLVER_COLORS
    t = np.arange(len(log.step))
    it = np.asarray(log.iterations)
    fig, ax = plt.subplots(4, 1, figsize=(8.5, 8), sharex=True)
    ax[0].plot(t, 1e3 * np.asarray(log.step), lw=0.8, color=c["nipm_step"],
               label="step (evaluation + solve)")
    ax[0].plot(t, 1e3 * np.asarray(log.solve), lw=0.8, color=c["nipm"], label="NIPM solve")
    ax[0].plot(t, 1e3 * np.asarray(log.eval), lw=0.8, color=c["eval"], label="evaluation")
    if log.retimed is not None and np.isfinite(log.retimed).any():
        ok = np.isfinite(log.retimed)
        ax[0].plot(t[ok], 1e3 * log.retimed[ok], lw=0.8, color=c["retimed"],
                   label="NIPM solve, best of 5")
    if budget_ms is not None:
        ax[0].axhline(budget_ms, color="k", ls="--", lw=0.8, label=f"budget {budget_ms:g} ms")
    ax[0].set_ylabel("time (ms)")
    ax[0].set_yscale("log")
    legend_outside(ax[0])
    ax[1].plot(t, it, lw=0.8, color=c["nipm"])
    ax[1].set_ylabel("NIPM iterations\nper tick")
    # only ticks that iterated: a warm-started tick may need no Newton iteration
    ax[2].plot(t[it > 0], 1e3 * np.asarray(log.solve)[it > 0] / it[it > 0], ".", ms=3,
               color=c["nipm"])
    ax[2].set_ylabel("ms per iteration\n(ticks that iterated)")
    ax[3].semilogy(t, np.maximum(np.asarray(log.kkt_max), 1e-18), lw=0.8, color=c["nipm"],
                   label="levels that converged")
    capped = [k for k, cl in enumerate(log.capped) if cl]
    if capped:
        top = max(float(np.max(log.kkt_max)), 1e-18) * 10
        ax[3].plot(capped, np.full(len(capped), top), "x", color="C3", ms=5,
                   label=f"a level at the iteration cap ({len(capped)} "
                         f"tick{'s' if len(capped) != 1 else ''}; KKT of a stalled iterate)")
    ax[3].set_ylabel("max KKT norm")
    ax[3].set_xlabel("control tick")
    legend_outside(ax[3])
    for a in ax:
        a.grid(alpha=0.3)
        for tick, label in marks:
            a.axvline(tick, color="gray", ls=":", lw=0.8)
    for tick, label in marks:
        ax[0].annotate(label, (tick, ax[0].get_ylim()[1]), fontsize=7, va="top", ha="left")
    ax[0].set_title(title, fontsize=9)
    fig.tight_layout()
    return save(fig, path, plt)


def plot_levels(path: Path, log: TickLog, names: Sequence[str], title: str) -> Path | None:
    """Paper Fig. 6: per level, NIPM iterations, remaining variables n_r, inactive rows.

    One colour per level (:func:`common.level_color`), the same in every panel.
    """
    plt = pyplot()
    if plt is None:
        return None
    li = np.asarray(log.level_iterations)
    nr = np.asarray(log.level_remaining)
    rows = 3 if log.level_inactive else 2
    fig, ax = plt.subplots(rows, 1, figsize=(8.5, 2.2 * rows + 0.6), sharex=True)
    t = np.arange(li.shape[0])
    for k, name in enumerate(names):
        color = level_color(k)
        ax[0].plot(t, li[:, k], lw=0.8, color=color, label=f"{k}: {name}")
        ax[1].plot(t, nr[:, k], lw=0.8, color=color)
        if log.level_inactive:
            ax[2].plot(t, np.asarray(log.level_inactive)[:, k], lw=0.8, color=color)
    ax[0].set_ylabel("Newton iterations")
    legend_outside(ax[0], title="level")
    ax[1].set_ylabel("remaining\nvariables n_r")
    if log.level_inactive:
        ax[2].set_ylabel("inactive rows\nm_inact")
    ax[-1].set_xlabel("control tick")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].set_title(title, fontsize=9)
    fig.tight_layout()
    return save(fig, path, plt)


def skeleton(hum: Humanoid, q: np.ndarray) -> tuple[list[np.ndarray], np.ndarray, dict]:
    """The robot at ``q`` as links, joints and end frames (world positions, m).

    Returns ``(links, joints, ends)``: segments parent joint -> joint and joint -> hand,
    sole and torso frames; the positions of the actuated joints (one row each; joints
    sharing an origin, such as a hip's three, share a row); ``ends[frame]``, the
    positions of the hand and sole frames.
    """
    model, data = hum.model, hum.data
    pin.framesForwardKinematics(model, data, q)
    links = []
    for i in range(2, model.njoints):
        links.append(np.array([data.oMi[model.parents[i]].translation, data.oMi[i].translation]))
    ends = {}
    for frame in (hum.left_foot, hum.right_foot, hum.left_hand, hum.right_hand, hum.torso):
        fid = model.getFrameId(frame)
        p = data.oMf[fid].translation.copy()
        links.append(np.array([data.oMi[model.frames[fid].parentJoint].translation, p]))
        ends[frame] = p
    joints = np.array([data.oMi[i].translation for i in range(1, model.njoints)])
    joints = np.unique(np.round(joints, 6), axis=0)
    return links, joints, ends


def plot_postures(path: Path, hum: Humanoid, q_start: np.ndarray, q_end: np.ndarray,
                  title: str, goal: np.ndarray | None = None,
                  extra: dict[str, np.ndarray] | None = None) -> Path | None:
    """The robot at the start (grey) and at the end (blue), seen from behind and the side.

    Links as lines, joints as dots, hands as squares (left filled, right open), soles as
    thick lines on the ground; ``goal``: the right-hand target (red star); ``extra``:
    labelled points to mark.
    """
    plt = pyplot()
    if plt is None:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(9, 5.2), gridspec_kw={"width_ratios": [1.25, 1]})
    views = [("back view (from -x): its right hand on the right", 1, "y (m)"),
             ("side view (from -y): its front on the right", 0, "x (m)")]
    styles = ((q_start, "0.65", 1.0, 3, "start"), (q_end, SOLVER_COLORS["nipm"], 1.8, 4, "final"))
    for ax, (name, h, xlabel) in zip(axes, views):
        for q, color, lw, ms, label in styles:
            links, joints, ends = skeleton(hum, q)
            for k, seg in enumerate(links):
                ax.plot(seg[:, h], seg[:, 2], color=color, lw=lw, solid_capstyle="round",
                        label=f"{label} posture (links)" if k == 0 else None)
            ax.plot(joints[:, h], joints[:, 2], "o", ms=ms,
                    mfc="white" if label == "start" else color, mec=color, mew=0.8, ls="none",
                    label=f"{label}: joints")
            for frame, mfc, what in ((hum.left_hand, color, "left hand"),
                                     (hum.right_hand, "white", "right hand")):
                p = ends[frame]
                ax.plot(p[h], p[2], "s", ms=ms + 2, mfc=mfc, mec=color, mew=1.0,
                        label=f"{label}: {what}" if label == "final" else None)
            half = hum.sole_half[1 if h == 1 else 0]
            for frame in (hum.left_foot, hum.right_foot):
                p = ends[frame]
                ax.plot([p[h] - half, p[h] + half], [p[2], p[2]], color=color, lw=3,
                        solid_capstyle="butt")
        if goal is not None:
            ax.plot(goal[h], goal[2], "*", color="#d62728", ms=12, label="right-hand target")
        for k, (label, p) in enumerate((extra or {}).items()):
            ax.plot(p[h], p[2], "x", ms=7, color=level_color(k + 3), label=label)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_aspect("equal")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("z (m)")
        ax.set_title(name, fontsize=8)
        ax.grid(alpha=0.3)
        if h == 1:
            ax.invert_xaxis()  # seen from behind: y grows to the left
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, -0.01))
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return save(fig, path, plt)
