"""Equality-type task terms on q̈ (docs/design.md#design-task-terms)."""

from .base import KinematicTask, LeastSquaresTerm, Task, TaskKinematics
from .com import CoMTask
from .gaze import DEFAULT_CAMERAS, CameraMount, GazeTask, default_camera
from .posture import PostureTask
from .reach import (
    DirectionTask,
    LineTask,
    OrientationTask,
    PlaneTask,
    PoseSplitTask,
    PoseTask,
    PositionDirectionTask,
    PositionTask,
)
from .se3 import SE3Task, spatial_acceleration, spatial_twist
from .task_points import TaskPoints, collinear, rigid_point_references

__all__ = [
    "LeastSquaresTerm",
    "Task",
    "KinematicTask",
    "TaskKinematics",
    "CoMTask",
    "TaskPoints",
    "PositionTask",
    "LineTask",
    "PlaneTask",
    "PositionDirectionTask",
    "PoseTask",
    "OrientationTask",
    "PoseSplitTask",
    "DirectionTask",
    "SE3Task",
    "PostureTask",
    "GazeTask",
    "CameraMount",
    "DEFAULT_CAMERAS",
    "default_camera",
    "spatial_twist",
    "spatial_acceleration",
    "collinear",
    "rigid_point_references",
]
