"""taskstack: prioritized acceleration-level QP robot control on Pinocchio.

The decision variable of every QP is the joint acceleration ``q̈`` (rad/s²).
See docs/design.md for the math; equation numbers like (3.2) refer to
R.J.M. van der Struijk, *Reach Tasks in QP Robot Control* (TU/e, 2019).

Quick start::

    import taskstack as ts
    robot = ts.load_robot("ur5")
    task = ts.PositionTask(robot, "tool0", target=[0.4, 0.2, 0.5], kp=3.0)
    ctrl = ts.SoftController(robot, [task])
    traj = ts.simulate(ctrl, q0=robot.neutral() + 0.5, duration=4.0)
"""

__version__ = "0.1.0"

from ._kernel_cache import install as _install_kernel_cache

_install_kernel_cache(__version__)  # before any kernel module is imported: kernels compile once per machine

from .collision import (  # noqa: E402
    CollisionDistance,
    Obstacle,
    PairReport,
    PairSelection,
    RobotCollisionModel,
    Shape,
    robot_collision_model,
    select_self_collision_pairs,
)
from .constraints import LinearInequality
from .controller import SoftController
from .exceptions import (
    AssetNotFoundError,
    InvalidParameterError,
    TaskPointSingularityError,
    TaskStackError,
    UnknownFrameError,
    UnknownCommandError,
    UnknownJointError,
    UnknownPhaseError,
    UnknownRobotError,
    UnknownSolverError,
    UnknownTaskError,
)
from .inequalities import InequalityTerm, JointBounds, PointHalfSpace
from .kinematics import FrameState, Kinematics, SpatialFrameState
from .robots import KNOWN_ROBOTS, RobotModel, example_robot_data_share, load_robot
from .stack import Level, LevelReport, StackOutput, StackStatistics, TaskStack
from .switching import (
    Command,
    Condition,
    DistanceAbove,
    DistanceBelow,
    ErrorBelow,
    SwitchContext,
    SwitchEvent,
    SwitchingController,
    SwitchOutput,
    TimeElapsed,
    Transition,
)
from .tasks.base import identity_weight
from .torque_limits import TorqueLimits
from .simulation import TaskLog, Trajectory, frame_poses, integrate, simulate
from .solvers import (DEFAULT_SOLVER, Certificate, QPBackend, QPResult, SolveStatus, available_solvers, certify,
                      check_solver, make_backend)
from .tasks import (
    DEFAULT_CAMERAS,
    CameraMount,
    DirectionTask,
    GazeTask,
    LeastSquaresTerm,
    LineTask,
    OrientationTask,
    PlaneTask,
    PoseSplitTask,
    PoseTask,
    PositionDirectionTask,
    PositionTask,
    PostureTask,
    CoMTask,
    SE3Task,
    Task,
    TaskPoints,
    default_camera,
    spatial_acceleration,
    spatial_twist,
)

__all__ = [
    # robots and kinematics
    "KNOWN_ROBOTS", "RobotModel", "load_robot", "example_robot_data_share", "Kinematics", "FrameState",
    "SpatialFrameState",
    # task terms (equality) and what they return
    "Task", "LeastSquaresTerm", "identity_weight", "TaskPoints", "PositionTask", "LineTask", "PlaneTask",
    "PositionDirectionTask", "PoseTask", "OrientationTask", "DirectionTask", "PoseSplitTask", "SE3Task",
    "PostureTask", "CoMTask", "GazeTask", "CameraMount", "DEFAULT_CAMERAS", "default_camera", "spatial_twist",
    "spatial_acceleration",
    # inequality terms and rows
    "InequalityTerm", "LinearInequality", "JointBounds", "TorqueLimits", "PointHalfSpace", "CollisionDistance",
    "Obstacle", "Shape", "PairReport", "PairSelection", "RobotCollisionModel", "robot_collision_model",
    "select_self_collision_pairs",
    # stacks and controllers
    "TaskStack", "Level", "LevelReport", "StackOutput", "StackStatistics", "SoftController",
    "SwitchingController", "SwitchContext", "SwitchOutput", "SwitchEvent", "Transition", "Condition", "Command",
    "ErrorBelow", "DistanceBelow", "DistanceAbove", "TimeElapsed",
    # QP back-ends and certification
    "DEFAULT_SOLVER", "QPBackend", "QPResult", "SolveStatus", "Certificate", "certify", "available_solvers",
    "check_solver", "make_backend",
    # simulation
    "simulate", "integrate", "Trajectory", "TaskLog", "frame_poses",
    # exceptions
    "TaskStackError", "InvalidParameterError", "TaskPointSingularityError", "AssetNotFoundError",
    "UnknownRobotError", "UnknownFrameError", "UnknownJointError", "UnknownSolverError", "UnknownPhaseError",
    "UnknownCommandError", "UnknownTaskError",
]

