"""Collision avoidance: primitive shapes fitted to the links, obstacles, self-collision pairs, and the
acceleration-level collision-distance inequality (docs/design.md#design-collision).

Quick start::

    import taskstack as ts
    from taskstack.collision import CollisionDistance, Obstacle

    robot = ts.load_robot("panda")
    ball = Obstacle.sphere(0.05, [0.4, 0.0, 0.5])
    avoid = CollisionDistance(robot, [ball], self_collision=True)   # robot–obstacle and self pairs
    stack = ts.TaskStack(robot, [[avoid], [pose_task], [posture]], hard=[ts.JointBounds(robot, 0.01)])
"""

from .distance import CollisionDistance, PairReport
from .geometry import Proximity, fcl_distance, shape_distance
from .obstacles import Obstacle
from .pairs import PairSelection, link_distance, select_self_collision_pairs, srdf_configurations, srdf_disabled_pairs
from .shapes import RobotCollisionModel, Shape, fit_capsule, fit_urdf_shapes, robot_collision_model

__all__ = [
    "CollisionDistance",
    "Obstacle",
    "PairReport",
    "PairSelection",
    "Proximity",
    "RobotCollisionModel",
    "Shape",
    "fcl_distance",
    "fit_capsule",
    "fit_urdf_shapes",
    "link_distance",
    "robot_collision_model",
    "select_self_collision_pairs",
    "shape_distance",
    "srdf_configurations",
    "srdf_disabled_pairs",
]
