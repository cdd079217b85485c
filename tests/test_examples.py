"""The humanoid examples (paper section 5) run end to end: a few ticks each, no plots.

Each script runs in a subprocess with tiny ``--steps`` and the CasADi SX virtual machine
(``--no-codegen``: no C compile on a cold cache), and its JSON is checked for the keys the
issue asks for. Talos needs example-robot-data; without it the scripts fall back to
pinocchio's sample humanoid (and say so), which ``--robot sample`` exercises here too.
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

KEYS = ("robot", "nv", "levels", "steps", "median_step_ms", "max_step_ms", "median_eval_ms",
        "median_solve_ms", "median_iterations", "max_iterations", "final_level_residuals")


def _talos_available() -> bool:
    try:
        from hlsp_model.robot import talos_urdf_path
        talos_urdf_path()
        return True
    except Exception:  # RobotModelNotFoundError, or a broken install
        return False


def run_example(script: str, tmp_path: Path, *args: str) -> dict:
    out = tmp_path / f"{script}.json"
    cmd = [sys.executable, str(EXAMPLES / f"{script}.py"), "--no-plot", "--no-codegen",
           "--json", str(out), "--out", str(tmp_path), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert proc.returncode == 0, f"{script} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    data = json.loads(out.read_text())
    for key in KEYS:
        assert key in data, f"{script}: JSON misses {key!r}"
    for key in ("median_step_ms", "max_step_ms", "median_solve_ms"):
        assert math.isfinite(data[key]) and data[key] > 0
    return data


ROBOTS = [pytest.param("talos", marks=pytest.mark.skipif(not _talos_available(),
                                                         reason="example-robot-data not installed")),
          "sample"]


@pytest.mark.parametrize("robot", ROBOTS)
def test_humanoid_stretch(tmp_path, robot):
    data = run_example("humanoid_stretch", tmp_path, "--steps", "4", "--robot", robot)
    assert data["steps"] == 4
    assert data["levels"] == ["joint limits", "feet and left hand", "CoM in support area",
                              "right hand", "velocity regularisation"]
    assert data["max_contact_position_error_m"] < 1e-3
    assert data["right_hand_distance_final_m"] < data["right_hand_distance_start_m"]
    assert data["warm_start"] and data["retimed_ticks"] == 4
    assert 0 < data["retimed_median_solve_ms"] <= data["retimed_median_step_ms"]


@pytest.mark.parametrize("robot", ROBOTS)
def test_humanoid_dynamics(tmp_path, robot):
    data = run_example("humanoid_dynamics", tmp_path, "--steps", "4", "--stretch-start", "1",
                       "--robot", robot)
    assert len(data["levels"]) == 6
    assert data["n_variables"] == data["nv"] + 36
    assert data["max_contact_position_error_m"] < 1e-4
    assert data["warm_start"] and data["retimed_ticks"] == 2


@pytest.mark.skipif(not _talos_available(), reason="the push scenario is set up for Talos; "
                    "pinocchio's sample humanoid loses its feet (install example-robot-data)")
def test_push_recovery(tmp_path):
    data = run_example("push_recovery", tmp_path, "--steps", "6", "--push-tick", "2",
                       "--push-ticks", "2", "--lower-ticks", "0", "6")
    assert len(data["levels"]) == 5
    assert "nipm_max_over_median_iterations" in data and "nipm_max_over_median_time" in data
    # the paper's configuration watched the same HLSPs and held the contacts too
    assert data["paper_nipm_max_iterations"] >= data["paper_nipm_median_iterations"] > 0
    assert data["paper_nipm_max_level2_residual"] < 1e-6
    try:
        import daqp  # noqa: F401
    except ImportError:
        return
    assert "peer_max_over_median_iterations" in data and "peer_max_over_median_time" in data
    assert data["peer_failures"] == 0
