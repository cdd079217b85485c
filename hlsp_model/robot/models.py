"""Ready-made robots: pinocchio's sample models and Talos from example-robot-data."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Iterator, List, Optional

import pinocchio as pin

from .model import Robot

TALOS_SUBPATH = Path("talos_data") / "robots" / "talos_reduced.urdf"
_ROBOTS_SUBDIR = Path("share") / "example-robot-data" / "robots"
_INSTALL_HINT = (
    "install the example-robot-data wheel: `pip install example-robot-data` "
    "(or this project's extra: `pip install hlsp[robots]`)"
)


class RobotModelNotFoundError(FileNotFoundError):
    """Raised when an optional robot description package is not installed."""


def _robots_directories() -> Iterator[Path]:
    """Candidate ``.../share/example-robot-data/robots`` directories, most specific first."""
    env = os.environ.get("EXAMPLE_ROBOT_DATA_MODEL_DIR")
    if env:
        yield Path(env)
    seen = set()
    for entry in sys.path:
        base = Path(entry or ".")
        # a site-packages directory holding the cmeel prefix, or the prefix's own site-packages
        candidates = [base / "cmeel.prefix"]
        if "cmeel.prefix" in base.parts:
            parts = base.parts
            candidates.append(Path(*parts[: parts.index("cmeel.prefix") + 1]))
        for prefix in candidates:
            if prefix not in seen:
                seen.add(prefix)
                yield prefix / _ROBOTS_SUBDIR
    for variable in ("CMAKE_PREFIX_PATH", "AMENT_PREFIX_PATH"):
        for prefix in os.environ.get(variable, "").split(os.pathsep):
            if prefix:
                yield Path(prefix) / _ROBOTS_SUBDIR


def example_robot_data_path(subpath: Path) -> Path:
    """Path of a file of example-robot-data's ``robots`` directory.

    Looks in ``$EXAMPLE_ROBOT_DATA_MODEL_DIR`` (an explicit override), then
    under the cmeel prefix of the installed wheel
    (``<site-packages>/cmeel.prefix/share/example-robot-data/robots``; the
    wheel ships no Python module to ask), then under the
    ``$CMAKE_PREFIX_PATH`` and ``$AMENT_PREFIX_PATH`` prefixes (robotpkg,
    conda or ROS installs).

    Raises
    ------
    RobotModelNotFoundError
        If the file is nowhere, with the install command in the message.
    """
    searched: List[str] = []
    for directory in _robots_directories():
        path = directory / subpath
        if path.is_file():
            return path
        searched.append(str(directory))
    shown = ", ".join(searched[:3]) + (f" and {len(searched) - 3} more" if len(searched) > 3 else "")
    raise RobotModelNotFoundError(
        f"{subpath} of example-robot-data not found (searched {shown or 'nowhere'}); {_INSTALL_HINT}"
    )


def talos_urdf_path() -> Path:
    """Path of Talos' ``talos_reduced.urdf`` from the optional example-robot-data wheel.

    Raises
    ------
    RobotModelNotFoundError
        If example-robot-data is not installed, telling how to install it.
    """
    return example_robot_data_path(TALOS_SUBPATH)


def talos(floating_base: bool = True) -> Robot:
    """PAL Robotics' Talos humanoid (``talos_reduced.urdf``): 32 joints and a free-flyer base.

    With the free-flyer root (the default) ``nq = 39`` and ``nv = 38``. The
    SRDF's ``half_sitting`` configuration is in ``robot.reference_configurations``
    when the SRDF file is installed.

    Raises
    ------
    RobotModelNotFoundError
        If example-robot-data is not installed.
    """
    urdf = talos_urdf_path()
    srdf: Optional[Path] = urdf.parents[1] / "srdf" / "talos.srdf"
    if not srdf.is_file():
        srdf = None
    return Robot.from_urdf(urdf, floating_base=floating_base, srdf=srdf)


def sample_humanoid(floating_base: bool = True) -> Robot:
    """pinocchio's sample humanoid (``pin.buildSampleModelHumanoid``): nq = 35, nv = 34 with its free-flyer."""
    return Robot(pin.buildSampleModelHumanoid(floating_base))


def sample_manipulator() -> Robot:
    """pinocchio's 6-DoF sample arm (``pin.buildSampleModelManipulator``)."""
    return Robot(pin.buildSampleModelManipulator())
