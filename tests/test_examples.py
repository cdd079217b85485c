"""The examples run end to end and hold what the README says of them.

Each script runs in a subprocess with tiny ``--steps`` and the CasADi SX virtual machine
(``--no-codegen``: no C compile on a cold cache), and its JSON is checked for the keys the
issue asks for and for the README's numbers that a few ticks can show (contact errors).
Talos and the Panda need example-robot-data; without it the humanoid scripts fall back to
pinocchio's sample humanoid (and say so), which ``--robot sample`` exercises here too.
Only a missing example-robot-data skips a test: a broken install fails.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

pytest.importorskip("pinocchio")

from hlsp_model.robot import (RobotModelNotFoundError, example_robot_data_path,  # noqa: E402
                              talos_urdf_path)

KEYS = ("robot", "nv", "levels", "steps", "median_step_ms", "max_step_ms", "median_eval_ms",
        "median_solve_ms", "median_iterations", "max_iterations", "final_level_residuals")

#: every script of examples/ and whether it is a simulation (``--steps``, ``--cold``)
SCRIPTS = {"quickstart": False, "humanoid_stretch": True, "humanoid_dynamics": True,
           "push_recovery": True, "equality_sweep": False, "bench_solver": False,
           "bench_external": False, "bench_model": False, "bench_threads": False,
           "panda_converge": False, "panda_obstacle": True, "bench_tick": False,
           "bench_jit_lapack": False, "cartpole_mpc": True, "profile_core": False}
HELPERS = {"common", "humanoid_common", "peers"}


def _installed(find) -> bool:
    """Whether example-robot-data provides a file; any other error is a broken install."""
    try:
        find()
        return True
    except RobotModelNotFoundError:
        return False


TALOS = _installed(talos_urdf_path)
PANDA = _installed(lambda: example_robot_data_path(Path("panda_description/urdf/panda.urdf")))


def run_script(script: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EXAMPLES / f"{script}.py"), *args],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


def run_example(script: str, tmp_path: Path, *args: str, keys=KEYS) -> dict:
    out = tmp_path / f"{script}.json"
    proc = run_script(script, "--no-plot", "--no-codegen", "--json", str(out),
                      "--out", str(tmp_path), *args)
    assert proc.returncode == 0, f"{script} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    data = json.loads(out.read_text())
    for key in keys:
        assert key in data, f"{script}: JSON misses {key!r}"
    for key in ("median_step_ms", "max_step_ms", "median_solve_ms"):
        if key in keys:
            assert math.isfinite(data[key]) and data[key] > 0
    return data


def test_every_script_is_listed():
    scripts = {p.stem for p in EXAMPLES.glob("*.py")} - HELPERS
    assert scripts == set(SCRIPTS), "a script of examples/ is missing from SCRIPTS (or gone)"


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_common_flags(script):
    """Every script takes the README's common flags (``--help`` lists them)."""
    proc = run_script(script, "--help", timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    flags = ["--json", "--out", "--no-plot"] + (["--steps", "--cold"] if SCRIPTS[script] else [])
    for flag in flags:
        assert flag in proc.stdout, f"{script} --help does not list {flag}"


ROBOTS = [pytest.param("talos", marks=pytest.mark.skipif(
              not TALOS, reason="example-robot-data not installed")),
          "sample"]


@pytest.mark.parametrize("robot", ROBOTS)
def test_humanoid_stretch(tmp_path, robot):
    data = run_example("humanoid_stretch", tmp_path, "--steps", "4", "--robot", robot)
    assert data["steps"] == 4
    assert data["levels"] == ["joint limits", "feet and left hand", "CoM in support area",
                              "right hand", "velocity regularisation"]
    # a first-order step drifts off the contacts by O(radius^2): 0.4-0.6 mm per tick at the
    # default radius 0.02 of the first ticks (the README's 0.01 mm is the median of the
    # full run, where the radius has shrunk; see test_humanoid_stretch_small_radius)
    rho = data["trust_radius_initial"]
    assert data["max_contact_position_error_m"] < 2.0 * rho ** 2
    assert data["right_hand_distance_final_m"] < data["right_hand_distance_start_m"]
    assert data["warm_start"] and data["retimed_ticks"] == 4
    assert 0 < data["retimed_median_solve_ms"] <= data["retimed_median_step_ms"]
    assert "capped_levels" in data and "capped_max_kkt_norm" in data


@pytest.mark.parametrize("robot", ROBOTS)
def test_humanoid_stretch_small_radius(tmp_path, robot):
    """At a trust radius of 0.002 the feet and left hand stay within 0.01 mm (README)."""
    data = run_example("humanoid_stretch", tmp_path, "--steps", "4", "--robot", robot,
                       "--trust-radius", "0.002", "--no-retime")
    assert data["max_contact_position_error_m"] < 1e-5
    assert data["right_hand_distance_final_m"] < data["right_hand_distance_start_m"]


@pytest.mark.parametrize("robot", ROBOTS)
def test_humanoid_dynamics(tmp_path, robot):
    data = run_example("humanoid_dynamics", tmp_path, "--steps", "4", "--stretch-start", "1",
                       "--robot", robot)
    assert len(data["levels"]) == 6
    assert data["n_variables"] == data["nv"] + 36
    # README: feet and left hand held to 0.003 mm (B, worst tick)
    assert data["max_contact_position_error_m"] < 3e-6
    assert data["warm_start"] and data["retimed_ticks"] == 2


@pytest.mark.skipif(not TALOS, reason="the push scenario is set up for Talos; "
                    "pinocchio's sample humanoid loses its feet (install example-robot-data)")
def test_push_recovery(tmp_path):
    data = run_example("push_recovery", tmp_path, "--steps", "6", "--push-tick", "2",
                       "--push-ticks", "2", "--lower-ticks", "0", "6")
    assert len(data["levels"]) == 5
    assert "nipm_max_over_median_iterations" in data and "nipm_max_over_median_time" in data
    # README: the feet stay in place throughout (0.012 mm)
    assert data["max_contact_position_error_m"] < 1.2e-5
    # the paper's configuration watched the same HLSPs and held the contacts too
    assert data["paper_nipm_max_iterations"] >= data["paper_nipm_median_iterations"] > 0
    assert data["paper_nipm_max_level2_residual"] < 1e-6
    try:
        import daqp  # noqa: F401
    except ImportError:
        return
    assert "peer_max_over_median_iterations" in data and "peer_max_over_median_time" in data
    assert data["peer_failures"] == 0
    assert data["daqp_version"] == data["peer_versions"]["daqp"] is not None


def test_push_recovery_on_the_sample_humanoid_says_why_it_fails(tmp_path):
    """Exit status 1 on the sample humanoid, with a sentence saying why and what to do."""
    proc = run_script("push_recovery", "--robot", "sample", "--steps", "8", "--push-tick", "3",
                      "--push-ticks", "5", "--lower-ticks", "0", "8", "--no-plot",
                      "--no-codegen", "--no-paper", "--no-peer", "--out", str(tmp_path))
    if proc.returncode == 0:
        pytest.skip("the sample humanoid held its feet in this short run")
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "exit status 1" in proc.stdout and "tuned for Talos" in proc.stdout
    assert "example-robot-data" in proc.stdout


@pytest.mark.skipif(not PANDA, reason="example-robot-data not installed (the Panda)")
def test_panda_converge(tmp_path):
    data = run_example("panda_converge", tmp_path, "--max-iter", "60",
                       keys=("robot", "nq", "levels", "runs"))
    assert data["nq"] == 7
    assert data["levels"] == ["joint limits", "hand position", "hand pointing down", "posture"]
    reach = data["runs"]["reachable target"]
    assert reach["status"] == "converged"
    assert reach["hand_position_error_m"] < 1e-9          # by pinocchio
    assert reach["hand_tilt_deg"] < 1e-6
    assert reach["level_residuals"]["joint limits"] == 0.0
    # the lexicographic optimum of the IPOPT cascade, from the start and from our answer
    for start in ("from_the_start", "from_our_answer"):
        assert reach[f"ipopt_{start}"]["comparison"] == "equal"
    far = data["runs"]["out-of-reach target"]
    assert far["status"] in ("converged", "max_iter", "radius_collapsed")
    assert far["level_residuals"]["joint limits"] == 0.0
    # out of reach: the hand stops short, by at least the distance beyond the arm's reach
    assert far["hand_position_error_m"] > 0.2


def run_without_example_robot_data(script: str, tmp_path) -> None:
    """Run an example with example-robot-data made missing: it says so and exits with 0."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    code = "\n".join([
        "import runpy, sys",
        "import hlsp_model.robot as robot",
        "def missing(subpath):",
        "    raise robot.RobotModelNotFoundError(f'{subpath} not found (test)')",
        "robot.example_robot_data_path = missing",
        f"sys.argv = ['{script}.py', '--no-plot', '--out', sys.argv[1]]",
        f"runpy.run_path({str(EXAMPLES / (script + '.py'))!r}, run_name='__main__')"])
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                          text=True, timeout=60, env=env, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "example-robot-data" in proc.stdout and "not installed" in proc.stdout


def test_panda_converge_without_example_robot_data(tmp_path):
    """Without example-robot-data the Panda example says so and exits with status 0."""
    run_without_example_robot_data("panda_converge", tmp_path)


@pytest.mark.skipif(not PANDA, reason="example-robot-data not installed (the Panda)")
def test_panda_obstacle(tmp_path):
    """Collision avoidance on level 1: never below d_min beyond the linearisation error."""
    data = run_example("panda_obstacle", tmp_path, "--steps", "60",
                       keys=("robot", "nq", "levels", "steps", "d_min_m", "ours", "pink"))
    assert data["nq"] == 7 and data["steps"] == 60
    assert data["levels"] == ["limits and collisions", "hand position", "hand pointing down", "posture"]
    assert data["n_self_pairs"] > 0 and data["n_ball_pairs"] > 0
    ours = data["ours"]
    assert len(ours["ball_distance_m"]) == 60
    # the ball is reached in the first ticks: the margin is active
    assert ours["min_ball_distance_m"] < data["d_min_m"] + 1e-3
    assert ours["max_below_d_min_m"] <= ours["max_linearisation_shortfall_m"] + 1e-9
    assert ours["max_below_d_min_m"] < 1e-3
    assert ours["hand_error_m"][-1] < ours["hand_error_m"][0]
    for key in ("median_step_ms", "max_step_ms"):
        assert math.isfinite(ours[key]) and ours[key] > 0
    try:
        import pink  # noqa: F401
        import qpsolvers
    except ImportError:
        assert data["pink"] is None
        return
    if "daqp" in qpsolvers.available_solvers:
        assert data["pink"]["min_distance_m"] > 0 and len(data["pink"]["hand_error_m"]) == 60


def test_panda_obstacle_without_example_robot_data(tmp_path):
    """Without example-robot-data the obstacle example says so and exits with status 0."""
    run_without_example_robot_data("panda_obstacle", tmp_path)


def test_profile_core_names_the_compiled_functions(tmp_path):
    """The profiling aid keeps numba's object code and names the compiled functions for
    ``perf`` (``/tmp/perf-<pid>.map``); without perf it runs the workload only."""
    from solver import core
    if not core.compiled_path_enabled():
        pytest.skip("numba is not installed (or HLSP_COMPILED=0)")
    out = tmp_path / "profile_core.json"
    proc = run_script("profile_core", "--no-perf", "--seconds", "0.2", "--warm",
                      "--json", str(out), "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    stats = json.loads(out.read_text())["workload"]
    assert stats["solves"] > 0 and stats["cases"] == 8
    # the solver's compiled functions (dozens), not just numba's reference counting (6)
    assert stats["named_functions"] > 30, stats


def test_profile_core_counts_by_calling_function():
    """--refcounts' bookkeeping: gdb's return addresses land in the function whose range
    holds them (the perf map's), per kind; an address outside every range is ``other``."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("profile_core", EXAMPLES / "profile_core.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    symbols = [(0x2000, 0x100, "solver.b"), (0x1000, 0x80, "solver.a")]
    lines = ["0 1010 3", "1 1010 2", "0 20ff 5", "2 2000 1", "0 1080 7", "1 fff 4"]
    counts = mod.count_by_function(lines, symbols)
    assert dict(counts["reference increments"]) == {"solver.a": 3, "solver.b": 5, "other": 7}
    assert dict(counts["reference decrements"]) == {"solver.a": 2, "other": 4}
    assert dict(counts["allocations"]) == {"solver.b": 1}
