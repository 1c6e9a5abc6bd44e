"""Self-collision pair selection.

Every pair of collision links is a candidate, except

* **rigid** pairs — links moved by the same joint of the controlled model
  (rigidly attached across fixed joints and locked joints: after the Panda's
  fingers are locked, link7, hand and both fingers are one body); their
  distance cannot change;
* **adjacent** pairs — links whose moving joints are parent and child in the
  kinematic tree (one joint between them), again across fixed joints;
* pairs **touching at the neutral configuration** (``pin.neutral``) or at a
  default configuration of the robot (the SRDF's ``group_state`` entries):
  distance ≤ ``touch_margin``;
* pairs **disabled in the robot's SRDF** (``<disable_collisions link1= link2=>``),
  when the robot ships one.

:func:`select_self_collision_pairs` returns the kept pairs together with the
reason each other pair was dropped, so that the selection can be inspected.
"""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pinocchio as pin

from ..exceptions import AssetNotFoundError, InvalidParameterError
from .geometry import shape_distance
from .shapes import RobotCollisionModel, robot_collision_model


def srdf_disabled_pairs(srdf_path) -> set[frozenset[str]]:
    """The ``<disable_collisions link1=... link2=...>`` pairs of an SRDF file, as frozensets of link names.

    Raises:
        AssetNotFoundError: the file does not exist or is not valid XML.
    """
    path = Path(srdf_path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise AssetNotFoundError(f"cannot read SRDF {path}: {exc}") from exc
    out = set()
    for el in root.iter("disable_collisions"):
        a, b = el.get("link1"), el.get("link2")
        if a and b and a != b:
            out.add(frozenset((a, b)))
    return out


def srdf_configurations(robot, srdf_path=None) -> dict[str, np.ndarray]:
    """Configurations of the controlled model named by the SRDF's ``group_state`` entries.

    Joints a state does not mention, and locked joints, keep their neutral value;
    values are clipped into the position limits.
    """
    path = robot.srdf_path if srdf_path is None else srdf_path
    if path is None:
        return {}
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise AssetNotFoundError(f"cannot read SRDF {path}: {exc}") from exc
    model = robot.model
    out: dict[str, np.ndarray] = {}
    for state in root.iter("group_state"):
        q = pin.neutral(model)
        touched = False
        for j in state.iter("joint"):
            name, value = j.get("name"), j.get("value")
            if name is None or value is None or not model.existJointName(name):
                continue
            jm = model.joints[model.getJointId(name)]
            vals = [float(x) for x in value.split()]
            if jm.nq == len(vals):
                q[jm.idx_q: jm.idx_q + jm.nq] = vals
                touched = True
        if touched:
            q = np.clip(q, model.lowerPositionLimit, model.upperPositionLimit)
            out[state.get("name", f"state_{len(out)}")] = q
    return out


@dataclass(frozen=True)
class PairSelection:
    """Result of self-collision pair selection.

    Attributes:
        pairs: Kept pairs ``(link_a, link_b)``, ``link_a`` before ``link_b`` in model order.
        excluded: Dropped pair → reason (``"rigid"``, ``"adjacent"``, ``"touching at <config>"``,
            ``"SRDF"``); a pair dropped for several reasons lists the first.
        configurations: The configurations checked for touching pairs, by name.
    """

    pairs: tuple[tuple[str, str], ...]
    excluded: dict[tuple[str, str], str]
    configurations: dict[str, np.ndarray]

    def reason(self, link_a: str, link_b: str) -> str | None:
        """Why the pair was dropped, or None if it is kept (or not a pair of collision links)."""
        return self.excluded.get((link_a, link_b), self.excluded.get((link_b, link_a)))


def _link_placements(robot, links: Iterable[str], q: np.ndarray) -> dict[str, pin.SE3]:
    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return {name: pin.SE3(data.oMf[robot.frame_id(name)]) for name in links}


def link_distance(robot, collision_model: RobotCollisionModel, link_a: str, link_b: str, q) -> float:
    """Distance (m, < 0 in penetration) between the shapes of two links at configuration ``q``."""
    place = _link_placements(robot, (link_a, link_b), np.asarray(q, dtype=float))
    best = np.inf
    for sa in collision_model.shapes(link_a):
        for sb in collision_model.shapes(link_b):
            d = shape_distance(sa, place[link_a] * sa.placement, sb, place[link_b] * sb.placement).distance
            best = min(best, d)
    return float(best)


def select_self_collision_pairs(robot, collision_model: RobotCollisionModel | None = None, *,
                                srdf: bool | str | Path = True, touch_margin: float = 1e-3,
                                configurations: dict[str, Sequence[float]] | None = None) -> PairSelection:
    """Choose the self-collision pairs of ``robot`` (see the module docstring for the rules).

    Args:
        robot: A :class:`~taskstack.robots.RobotModel`.
        collision_model: Link shapes; default :func:`robot_collision_model(robot) <robot_collision_model>`.
        srdf: True to honour the robot's SRDF (if it ships one), False to ignore it, or an SRDF path.
        touch_margin: Pairs closer than this (m) at a checked configuration are dropped.
        configurations: Extra configurations (name → q) to check for touching pairs; the neutral
            configuration and the SRDF's ``group_state`` configurations are always checked.

    Raises:
        InvalidParameterError: negative ``touch_margin`` or a configuration of the wrong size.
    """
    if collision_model is None:
        collision_model = robot_collision_model(robot)
    margin = float(touch_margin)
    if not np.isfinite(margin) or margin < 0:
        raise InvalidParameterError(f"touch_margin must be finite and >= 0 (m), got {touch_margin!r}")
    model = robot.model
    links = collision_model.link_names
    joint_of = {name: model.frames[robot.frame_id(name)].parentJoint for name in links}
    srdf_path = robot.srdf_path if srdf is True else (None if srdf is False else Path(srdf))
    disabled = srdf_disabled_pairs(srdf_path) if srdf_path is not None else set()
    configs = {"neutral": pin.neutral(model)}
    if srdf_path is not None:
        configs.update({f"SRDF state {k!r}": v for k, v in srdf_configurations(robot, srdf_path).items()})
    for name, q_given in (configurations or {}).items():
        q = np.asarray(q_given, dtype=float)
        if q.shape != (model.nq,) or not np.all(np.isfinite(q)):
            raise InvalidParameterError(f"configuration {name!r} must be a finite vector of size {model.nq}, got {q}")
        configs[name] = q
    placements = {name: _link_placements(robot, links, q) for name, q in configs.items()}

    kept, excluded = [], {}
    for a, b in itertools.combinations(links, 2):
        ja, jb = joint_of[a], joint_of[b]
        if ja == jb:
            excluded[(a, b)] = "rigid"
            continue
        if model.parents[ja] == jb or model.parents[jb] == ja:
            excluded[(a, b)] = "adjacent"
            continue
        if frozenset((a, b)) in disabled:
            excluded[(a, b)] = "SRDF"
            continue
        touching = None
        for cname, place in placements.items():
            d = min(shape_distance(sa, place[a] * sa.placement, sb, place[b] * sb.placement).distance
                    for sa in collision_model.shapes(a) for sb in collision_model.shapes(b))
            if d <= margin:
                touching = cname
                break
        if touching is not None:
            excluded[(a, b)] = f"touching at {touching}"
            continue
        kept.append((a, b))
    return PairSelection(tuple(kept), excluded, configs)
