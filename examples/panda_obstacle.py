"""Collision avoidance as the top priority: the Panda reaches past a moving ball, beside pink.

The Franka Panda of example-robot-data with its fingers locked (7 joints), in real-time
mode (one S-HLSP step per 10 ms control tick, the joint angles as the unknown):

1. joint position limits, self-collision (one bounding capsule per collision mesh of the
   URDF, the pairs the SRDF and adjacency leave) and the robot's capsules against a ball
   that moves on a known path: signed distances ``d(q) >= d_min`` (m), the ball's centre
   a parameter set at every tick to where it will be at the end of the tick;
2. the hand (``panda_hand_tcp``) at a target position beyond the ball (3 equalities, m);
3. the hand pointing down (3 equalities, rad);
4. the posture: the SRDF's ``default`` configuration (7 equalities, rad).

The ball sweeps across the straight path from the start to the target, then passes
through the target itself, so the arm must first go around it and then give way. The
trust radius (the largest joint step per tick) is the smallest joint velocity limit
times the tick, so no joint exceeds its velocity limit.

Beside it, the same run with pink (differential IK, weighted tasks, DAQP): a
``FrameTask`` on the hand and a ``PostureTask``, its configuration and velocity limits,
and its ``SelfCollisionBarrier`` on a pinocchio ``GeometryModel`` of the same capsules
plus the ball (a coal sphere whose placement follows the same path), with the same
pairs and ``d_min``. Both runs are checked by coal (``pinocchio.computeDistances``) at
every reached configuration, with the ball where it is at that time.

Prints, for both: the smallest distance over the run (self and ball), how far below
``d_min`` it went, the hand's final and median distance to the target, time per tick;
writes JSON and a PNG (distances and hand error over time, the hand's path and the
ball's, time per tick).

    python examples/panda_obstacle.py [--steps 400] [--no-codegen] [--no-pink] [--cold]
        [--json out/panda_obstacle.json] [--out out] [--no-plot]

Needs example-robot-data (``pip install -e ".[robots]"``); without it the script says so
and exits with status 0. Without pink (``pip install pin-pink daqp``) only our run is made.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import hlsp_model as hm  # noqa: E402
from common import SOLVER_COLORS, legend_outside, parser, pyplot, save, write_outputs  # noqa: E402
from hlsp_model.robot import (CapsuleModel, RobotModelNotFoundError, Sphere,  # noqa: E402
                              collision_avoidance, example_robot_data_path,
                              frame_orientation_task, frame_position_task,
                              joint_position_limits, posture_task)
from panda_converge import HAND, R_DOWN, URDF, load_panda  # noqa: E402
from solver import single_blas_thread  # noqa: E402
from solver.sequential import TrustRegion  # noqa: E402

DT = 0.01                                        # s per control tick
D_MIN = 0.02                                     # m kept between any two capsules
BALL_RADIUS = 0.06                               # m
TARGET = np.array([0.55, 0.0, 0.15])             # m, in the base frame
PINK_BARRIER_GAIN = 1.0 / DT                     # pink: J dq >= -gain dt (d - d_min), our rows at gain dt = 1
PINK_COSTS = {"position": 1.0, "orientation": 0.1, "posture": 1e-3}   # position first, as ours


def ball_centre(t: float) -> np.ndarray:
    """Where the ball is at time ``t`` (s): across the path to the target, then through it."""
    across = np.array([0.43, 0.15 * np.sin(2 * np.pi * t / 2.0), 0.33])
    if t <= 2.0:
        return across
    # from t = 2 s: down to the target and through it, then back up
    s = min((t - 2.0) / 1.5, 1.0)
    through = TARGET + np.array([0.0, 0.0, 0.02])
    return (1 - np.sin(np.pi * s)) * np.array([0.43, 0.0, 0.33]) + np.sin(np.pi * s) * through


def build(robot, q_ready, capsules, codegen):
    """The four levels above; the ball's centre a parameter."""
    h = hm.Hierarchy()
    q = h.variable("q", robot.nq)
    ball = Sphere(h.parameter("ball", 3), BALL_RADIUS, name="ball")
    pairs = capsules.self_collision_pairs() + capsules.obstacle_pairs(robot, [ball])
    h.add_level(joint_position_limits(robot, q) + [collision_avoidance(robot, q, pairs, D_MIN)],
                name="limits and collisions")
    h.add_level(frame_position_task(robot, q, HAND, TARGET), name="hand position")
    h.add_level(frame_orientation_task(robot, q, HAND, R_DOWN), name="hand pointing down")
    h.add_level(posture_task(robot, q, q_ready), name="posture")
    return h.compile(codegen=codegen)


class Checker:
    """Independent distances by coal: the capsules as a GeometryModel plus the ball."""

    def __init__(self, robot, capsules):
        import coal

        self.model = robot.model
        self.geometry = capsules.geometry_model(robot)
        self.n_self = len(self.geometry.collisionPairs)
        names = {obj.name: i for i, obj in enumerate(self.geometry.geometryObjects)}
        self.ball = self.geometry.addGeometryObject(
            pin.GeometryObject("ball", 0, 0, pin.SE3.Identity(), coal.Sphere(BALL_RADIUS)))
        for n in capsules.moving_shapes(robot):
            self.geometry.addCollisionPair(pin.CollisionPair(names[n], self.ball))
        self.data = self.model.createData()
        self.gdata = pin.GeometryData(self.geometry)

    def place_ball(self, centre: np.ndarray) -> None:
        self.geometry.geometryObjects[self.ball].placement = pin.SE3(np.eye(3), np.asarray(centre, float))

    def distances(self, q: np.ndarray, centre: np.ndarray) -> tuple[float, float]:
        """Smallest self-collision and ball distance (m) at ``q`` with the ball at ``centre``."""
        self.place_ball(centre)
        pin.computeDistances(self.model, self.data, self.geometry, self.gdata, q)
        d = np.array([r.min_distance for r in self.gdata.distanceResults])
        return float(d[: self.n_self].min()), float(d[self.n_self:].min())


def hand_error(robot, q: np.ndarray) -> float:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return float(np.linalg.norm(data.oMf[robot.model.getFrameId(HAND)].translation - TARGET))


def hand_position(robot, q: np.ndarray) -> np.ndarray:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return data.oMf[robot.model.getFrameId(HAND)].translation.copy()


def run_ours(prob, robot, q_ready, checker, steps, radius, warm_start) -> dict:
    # a fixed radius: the ball's motion changes level 1's residual between ticks, which the
    # ratio of actual to predicted reduction would blame on the step (and shrink the radius)
    ctrl = prob.controller(trust_region=TrustRegion(radius=radius, min_radius=radius,
                                                    max_radius=radius), warm_start=warm_start)
    u = q_ready.copy()
    log = {"self": [], "ball": [], "hand": [], "hand_xyz": [], "step_ms": [], "iterations": [],
           "shortfall": [], "eval_ms": [], "solve_ms": []}
    with single_blas_thread():
        ctrl.warm_up(u, {"ball": ball_centre(DT)})      # not a tick: forgotten
        for k in range(steps):
            t_next = (k + 1) * DT
            params = {"ball": ball_centre(t_next)}
            t0 = time.perf_counter()
            u_next = ctrl.step(u, params)
            log["step_ms"].append(1e3 * (time.perf_counter() - t0))
            log["iterations"].append(ctrl.last.hlsp_iterations)
            log["eval_ms"].append(1e3 * ctrl.last.eval_time)
            log["solve_ms"].append(1e3 * ctrl.last.solve_time)
            # linearisation error of the collision rows the step brought to d_min (outside the
            # timing): the distance the linear model promised minus the one reached
            before, after = prob.linearize(u, params)[0], prob.linearize(u_next, params)[0]
            predicted = (D_MIN - before.lb) + before.A_in @ (u_next - u)
            at_margin = predicted <= D_MIN + 1e-6
            log["shortfall"].append(float(np.max(predicted[at_margin] - (D_MIN - after.lb[at_margin]),
                                                 initial=0.0)))
            u = u_next
            d_self, d_ball = checker.distances(u, ball_centre(t_next))
            log["self"].append(d_self)
            log["ball"].append(d_ball)
            log["hand"].append(hand_error(robot, u))
            log["hand_xyz"].append(hand_position(robot, u))
    return summary(log)


def run_pink(robot, q_ready, capsules, checker, steps) -> dict | None:
    """The same scene with pink; ``None`` when pink, qpsolvers or DAQP is missing."""
    try:
        import pink
        import pink.exceptions
        import qpsolvers
        from pink.barriers import SelfCollisionBarrier
        from pink.tasks import FrameTask, PostureTask
    except ImportError:
        return None
    if "daqp" not in qpsolvers.available_solvers:
        return None
    model = robot.model
    geometry, gdata = checker.geometry, pin.GeometryData(checker.geometry)
    hand = FrameTask(HAND, position_cost=PINK_COSTS["position"],
                     orientation_cost=PINK_COSTS["orientation"])
    hand.set_target(pin.SE3(R_DOWN, TARGET))
    posture = PostureTask(cost=PINK_COSTS["posture"])
    posture.set_target(q_ready)
    barrier = SelfCollisionBarrier(n_collision_pairs=len(geometry.collisionPairs),
                                   gain=PINK_BARRIER_GAIN, safe_displacement_gain=1.0, d_min=D_MIN)
    checker.place_ball(ball_centre(DT))
    q = q_ready.copy()
    conf = pink.Configuration(model, model.createData(), q, collision_model=geometry,
                              collision_data=gdata)
    log = {"self": [], "ball": [], "hand": [], "hand_xyz": [], "step_ms": [], "iterations": []}
    failures = 0
    with single_blas_thread():
        for k in range(steps):
            t_next = (k + 1) * DT
            t0 = time.perf_counter()
            checker.place_ball(ball_centre(t_next))
            conf.update(q)                      # kinematics, distances with the ball at t_next
            try:
                v = pink.solve_ik(conf, [hand, posture], DT, solver="daqp", barriers=[barrier],
                                  safety_break=False)
            except pink.exceptions.NoSolutionFound:
                failures += 1
                v = np.zeros(model.nv)
            q = pin.integrate(model, q, v * DT)
            log["step_ms"].append(1e3 * (time.perf_counter() - t0))
            d_self, d_ball = checker.distances(q, ball_centre(t_next))
            log["self"].append(d_self)
            log["ball"].append(d_ball)
            log["hand"].append(hand_error(robot, q))
            log["hand_xyz"].append(hand_position(robot, q))
    out = summary(log)
    out["qp_failures"] = failures
    return out


def summary(log: dict) -> dict:
    d_self, d_ball, hand = (np.array(log[k]) for k in ("self", "ball", "hand"))
    d_all = np.minimum(d_self, d_ball)
    out = {"min_distance_m": float(d_all.min()), "min_self_distance_m": float(d_self.min()),
           "min_ball_distance_m": float(d_ball.min()),
           "max_below_d_min_m": float(max(0.0, D_MIN - d_all.min())),
           "final_hand_error_m": float(hand[-1]), "median_hand_error_m": float(np.median(hand)),
           "median_step_ms": float(np.median(log["step_ms"])),
           "max_step_ms": float(np.max(log["step_ms"])),
           "self_distance_m": d_self, "ball_distance_m": d_ball, "hand_error_m": hand,
           "hand_path_m": np.array(log["hand_xyz"]), "step_ms": np.array(log["step_ms"])}
    if log["iterations"]:
        out["median_iterations"] = float(np.median(log["iterations"]))
        out["max_iterations"] = int(np.max(log["iterations"]))
        out["max_linearisation_shortfall_m"] = float(np.max(log["shortfall"]))
        out["median_eval_ms"] = float(np.median(log["eval_ms"]))
        out["median_solve_ms"] = float(np.median(log["solve_ms"]))
    return out


def report(name: str, r: dict) -> None:
    below = r["max_below_d_min_m"]
    print(f"  {name:28s} min distance {1e3 * r['min_distance_m']:7.2f} mm (self "
          f"{1e3 * r['min_self_distance_m']:.1f}, ball {1e3 * r['min_ball_distance_m']:.2f}; "
          + (f"{1e3 * below:.3f} mm below d_min" if below > 0 else "never below d_min")
          + f"); hand error final {1e3 * r['final_hand_error_m']:.2f} mm, median "
          f"{1e3 * r['median_hand_error_m']:.1f} mm; per tick median {r['median_step_ms']:.2f} ms, "
          f"max {r['max_step_ms']:.2f} ms")


def plot(path: Path, steps: int, runs: dict) -> Path | None:
    plt = pyplot()
    if plt is None:
        return None
    t = DT * np.arange(1, steps + 1)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    colors = {"S-HLSP (ours)": SOLVER_COLORS["nipm"], "pink": SOLVER_COLORS["daqp"]}
    ax = axes[0, 0]
    for name, r in runs.items():
        ax.plot(t, 1e3 * np.asarray(r["ball_distance_m"]), color=colors[name], lw=1.6, label=f"{name}: ball")
        ax.plot(t, 1e3 * np.asarray(r["self_distance_m"]), color=colors[name], lw=1.0, ls="--",
                label=f"{name}: self")
    ax.axhline(1e3 * D_MIN, color="k", lw=0.8, ls=":", label="d_min")
    lowest = min(r["min_distance_m"] for r in runs.values())
    ax.set_ylim(bottom=min(0.0, 1e3 * lowest) - 2, top=150)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("smallest distance, by coal (mm)")
    ax.set_title("closest capsule pair (solid: to the ball; dashed: self)", fontsize=9)
    ax.grid(alpha=0.3)
    legend_outside(ax)
    ax = axes[0, 1]
    for name, r in runs.items():
        ax.semilogy(t, np.maximum(1e3 * np.asarray(r["hand_error_m"]), 1e-6), color=colors[name], label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("hand distance to the target (mm)")
    ax.set_title("level 2 (ours) / the weighted hand task (pink)", fontsize=9)
    ax.grid(alpha=0.3)
    legend_outside(ax)
    ax = axes[1, 0]
    ball = np.array([ball_centre(x) for x in t])
    ax.plot(ball[:, 1], ball[:, 2], color="0.5", lw=1.0, label="ball centre")
    ax.add_patch(plt.Circle((ball[-1, 1], ball[-1, 2]), BALL_RADIUS, color="0.8", alpha=0.5))
    for name, r in runs.items():
        path_xyz = np.asarray(r["hand_path_m"])
        ax.plot(path_xyz[:, 1], path_xyz[:, 2], color=colors[name], lw=1.6, label=f"hand, {name}")
    ax.plot(TARGET[1], TARGET[2], "k*", ms=12, label="target")
    ax.set_aspect("equal")
    ax.set_xlabel("y (m)")
    ax.set_ylabel("z (m)")
    ax.set_title("front view (from +x): the hand and the ball", fontsize=9)
    ax.grid(alpha=0.3)
    legend_outside(ax)
    ax = axes[1, 1]
    for name, r in runs.items():
        ax.plot(t, r["step_ms"], color=colors[name], lw=0.8, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("time per tick (ms)")
    ax.set_title("wall time per control tick", fontsize=9)
    ax.grid(alpha=0.3)
    legend_outside(ax)
    fig.suptitle("Franka Panda and a moving ball: collision avoidance on level 1 (S-HLSP) vs "
                 "pink's barriers", fontsize=10)
    fig.tight_layout()
    return save(fig, path, plt)


def main(argv=None) -> int:
    ap = parser(__doc__, "panda_obstacle", steps=400)
    ap.add_argument("--no-codegen", action="store_true", help="CasADi SX virtual machine, no C")
    ap.add_argument("--no-pink", action="store_true", help="skip the pink run")
    args = ap.parse_args(argv)

    try:
        robot, q_ready = load_panda()
        urdf = example_robot_data_path(URDF)
    except RobotModelNotFoundError as exc:
        print(f"this example needs the Franka Panda of example-robot-data, which is not "
              f"installed: {exc}. Nothing to run (exit status 0).")
        return 0
    srdf = urdf.parents[1] / "srdf" / "panda.srdf"
    t0 = time.perf_counter()
    capsules = CapsuleModel.from_urdf(robot, urdf, srdf=srdf if srdf.is_file() else None)
    n_ball = len(capsules.moving_shapes(robot))
    print(f"robot: Franka Panda (example-robot-data), fingers locked; nq = nv = {robot.nq}; "
          f"{len(capsules.shapes)} bounding capsules fitted in {time.perf_counter() - t0:.2f} s, "
          f"{len(capsules.pairs)} self-collision pairs, {n_ball} against the ball")
    t0 = time.perf_counter()
    prob = build(robot, q_ready, capsules, codegen=False if args.no_codegen else "auto")
    cg = prob.codegen
    print(f"hierarchy: {prob}; built in {time.perf_counter() - t0:.2f} s "
          + ("(SX virtual machine)" if cg is None else "(C code from the cache)" if cg.cache_hit
             else f"(C code compiled in {cg.compile_time:.1f} s)"))
    radius = DT * float(np.min(robot.upper_velocity_limit))
    checker = Checker(robot, capsules)
    print(f"{args.steps} ticks of {1e3 * DT:.0f} ms; d_min = {1e3 * D_MIN:.0f} mm; trust radius "
          f"{radius:.4f} rad per tick (the smallest velocity limit times the tick)")
    runs = {"S-HLSP (ours)": run_ours(prob, robot, q_ready, checker, args.steps, radius,
                                      warm_start=not args.cold)}
    pink_run = None if args.no_pink else run_pink(robot, q_ready, capsules, checker, args.steps)
    if pink_run is not None:
        runs["pink"] = pink_run
    elif not args.no_pink:
        print("pink, qpsolvers or DAQP not installed (pip install pin-pink daqp): no pink run")
    print("results (distances by coal at every reached configuration):")
    for name, r in runs.items():
        report(name, r)
    ours = runs["S-HLSP (ours)"]
    print(f"  ours: per tick median {ours['median_eval_ms']:.2f} ms evaluation, "
          f"{ours['median_solve_ms']:.2f} ms HLSP ({ours['median_iterations']:.0f} Newton iterations, "
          f"max {ours['max_iterations']})")
    print(f"  ours: the linear model of the rows at d_min over-promised by at most "
          f"{1e3 * ours['max_linearisation_shortfall_m']:.3f} mm per tick; below d_min by "
          f"{1e3 * ours['max_below_d_min_m']:.3f} mm: "
          + ("within the linearisation error" if ours["max_below_d_min_m"]
             <= ours["max_linearisation_shortfall_m"] + 1e-9 else "MORE than the linearisation error"))
    if pink_run is not None:
        print(f"  pink: costs {PINK_COSTS}, barrier gain {PINK_BARRIER_GAIN:g} (x dt = "
              f"{PINK_BARRIER_GAIN * DT:g}), its velocity limits; {pink_run['qp_failures']} "
              f"infeasible QPs")
    data = {"robot": "panda", "nq": robot.nq, "levels": list(prob.level_names),
            "steps": args.steps, "dt_s": DT, "d_min_m": D_MIN, "trust_radius": radius,
            "n_capsules": len(capsules.shapes), "n_self_pairs": len(capsules.pairs),
            "n_ball_pairs": n_ball, "backend": prob.backend, "warm_start": not args.cold,
            "ours": runs["S-HLSP (ours)"], "pink": pink_run,
            "pink_settings": {"costs": PINK_COSTS, "barrier_gain": PINK_BARRIER_GAIN}}
    write_outputs(args, data, "panda_obstacle.png", plot, args.steps, runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
