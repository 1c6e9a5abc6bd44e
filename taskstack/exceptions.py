"""Exceptions raised by taskstack.

Every exception names the offending value and, where there is a finite set of
valid choices (robots, frames, joints, solvers), lists them.
"""

from __future__ import annotations

import difflib
from typing import Iterable


class TaskStackError(Exception):
    """Base class of every error raised by taskstack."""


class UnknownNameError(TaskStackError, KeyError):
    """A name (robot, frame, joint, solver) that is not one of the valid choices."""

    kind = "name"

    def __init__(self, name: str, choices: Iterable[str], hint: str = ""):
        self.name = name
        self.choices = sorted(choices)
        close = difflib.get_close_matches(str(name), self.choices, n=3)
        msg = f"unknown {self.kind} {name!r}"
        if close:
            msg += f" (did you mean {', '.join(repr(c) for c in close)}?)"
        msg += f"; valid {self.kind}s: {', '.join(self.choices)}"
        if hint:
            msg += f". {hint}"
        self.message = msg
        super().__init__(msg)

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return self.message


class UnknownRobotError(UnknownNameError):
    """Robot name that is neither a known example-robot-data arm nor a URDF path."""

    kind = "robot"


class UnknownFrameError(UnknownNameError):
    """Frame name that the robot model does not have."""

    kind = "frame"


class UnknownJointError(UnknownNameError):
    """Joint name that the robot model does not have."""

    kind = "joint"


class UnknownSolverError(UnknownNameError):
    """QP back-end name that is not available."""

    kind = "solver"


class UnknownPhaseError(UnknownNameError):
    """A phase name that the switching controller does not have."""

    kind = "phase"


class UnknownCommandError(UnknownNameError):
    """A command that no :class:`~taskstack.switching.Command` condition of the controller listens to."""

    kind = "command"


class UnknownTaskError(UnknownNameError):
    """A task name that a trajectory (or a stack) has no task of."""

    kind = "task"


class InvalidParameterError(TaskStackError, ValueError):
    """A parameter (gain, weight, shape, reference) with a bad value or shape."""


class TaskPointSingularityError(InvalidParameterError):
    """Task points that cannot specify the requested DoF.

    Three collinear points (or two coincident points) leave a rotation about
    their common line unspecified: the "task-point singularity" of thesis
    section 3.5.
    """


class AssetNotFoundError(TaskStackError, FileNotFoundError):
    """A robot description file (URDF, meshes) that cannot be found."""
