"""Equality-type task terms on q̈ (DESIGN.md section 2)."""

from .base import LeastSquaresTerm, Task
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
