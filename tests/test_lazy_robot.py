"""``hm.robot`` works after ``import hlsp_model as hm``, imported on first access.

``import hlsp_model`` stays light: pinocchio is loaded only when the robot part is used.
Checked in fresh interpreters, since this test session has long imported everything.
"""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_import_does_not_load_pinocchio_and_robot_is_lazy():
    out = run("""
        import sys
        import hlsp_model as hm
        assert "pinocchio" not in sys.modules, "import hlsp_model loaded pinocchio"
        assert "hlsp_model.robot" not in sys.modules
        assert "robot" in dir(hm)
        robot = hm.robot.sample_manipulator()
        assert isinstance(robot, hm.robot.Robot) and robot.nq == 6
        assert "pinocchio" in sys.modules
        import hlsp_model.robot
        assert hlsp_model.robot is hm.robot
        from hlsp_model import robot as r
        assert r is hm.robot
        print("ok")
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_star_import_stays_light_and_unknown_names_raise():
    out = run("""
        import sys
        from hlsp_model import *
        assert "pinocchio" not in sys.modules
        assert TrustRegion is not None
        import hlsp_model
        try:
            hlsp_model.no_such_name
        except AttributeError as exc:
            assert "no_such_name" in str(exc)
        else:
            raise SystemExit("no AttributeError")
        print("ok")
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_robot_attribute_in_this_process():
    pytest.importorskip("pinocchio")
    import hlsp_model as hm
    assert hm.robot.Robot.__name__ == "Robot"
