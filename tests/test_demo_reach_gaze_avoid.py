"""The scripted reach + gaze + avoidance demo meets d_s and its goals: every variant in the kinematic
simulation, the strict ones as episodes of the Gymnasium envs in PyBullet (``--sim pybullet``)."""

from __future__ import annotations

import json

import pytest
from _support import load_script

KEYS = {"min_distance_m", "safety_distance_m", "final_reach_error_m", "final_gaze_error_deg", "time_to_reach_s",
        "solver_failures", "success"}


def load_demo():
    return load_script("demo_reach_gaze_avoid.py")


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    demo = load_demo()
    out = tmp_path_factory.mktemp("demo")
    return demo, out, demo.main(["--sim", "kinematic", "--out", str(out), "--no-plots"])


def test_summary_has_every_variant_with_the_documented_fields(demo_run):
    demo, out, result = demo_run
    on_disk = json.loads((out / "summary.json").read_text())
    assert set(on_disk) == set(demo.VARIANTS)
    for variant in demo.VARIANTS:
        assert KEYS <= set(on_disk[variant]), variant


@pytest.mark.parametrize("variant", ["static_strict", "static_soft", "moving_strict", "moving_soft"])
def test_variant_keeps_the_safety_distance_and_reaches_while_looking(demo_run, variant):
    """Never closer than d_s − 5 mm to the obstacle; the hand reaches the goal (< 1 cm); gaze < 1°; no failed solve."""
    _, _, result = demo_run
    s = result["summary"][variant]
    assert s["min_distance_m"] >= s["safety_distance_m"] - 0.005
    assert s["final_reach_error_m"] < 0.01
    assert s["final_gaze_error_deg"] < 1.0
    assert s["solver_failures"] == 0
    assert s["time_to_reach_s"] is not None
    assert s["success"]


def test_the_obstacle_is_in_the_way(demo_run):
    """The scene is a real test of avoidance: the static sphere blocks the straight path, so the router detours,
    and the moving one comes within the influence distance."""
    demo, _, result = demo_run
    assert result["summary"]["static_strict"]["detours"] >= 1
    moving = result["results"]["moving_strict"]
    assert moving.min_distance.min() < demo.INFLUENCE_DISTANCE


def test_figures_are_written(tmp_path):
    demo = load_demo()
    demo.main(["--out", str(tmp_path), "--variant", "static_strict", "--duration", "1.0"])
    png = tmp_path / "static_strict.png"
    assert png.is_file() and png.stat().st_size > 20_000


PYBULLET_KEYS = KEYS | {"joint_tracking_error_rad", "detours", "collisions", "seed", "env_id", "robot", "steps"}
# Largest ‖q_ref − q‖∞ over the episode. Measured (seed 0, default env rates: 200 Hz physics, 20 Hz QP):
# 0.019 rad in static_strict and in moving_strict; the bound leaves 2.5× margin.
TRACKING_BOUND_RAD = 0.05


def check_pybullet_summary(s: dict, env_id: str) -> None:
    assert PYBULLET_KEYS <= set(s)
    assert s["env_id"] == env_id and s["seed"] == 0
    assert s["success"]
    assert s["min_distance_m"] >= s["safety_distance_m"] - 0.005
    assert s["collisions"] == 0
    assert s["solver_failures"] == 0
    assert s["final_reach_error_m"] < 0.01 and s["final_gaze_error_deg"] < 1.0
    assert s["time_to_reach_s"] is not None
    assert 0 < s["steps"] <= 60  # the default 6 s at 0.1 s per env step
    assert s["detours"] >= 1  # the panel is in the way: the policy's reference goes over it
    assert s["joint_tracking_error_rad"] < TRACKING_BOUND_RAD


def test_pybullet_static_strict_episode_succeeds_and_keeps_the_safety_distance(tmp_path):
    """--sim pybullet drives ReachGazeAvoid-v0 with the scripted policy: success, d_s − 5 mm, joints tracked."""
    pytest.importorskip("pybullet")
    demo = load_demo()
    result = demo.main(["--sim", "pybullet", "--out", str(tmp_path), "--variant", "static_strict", "--no-plots"])
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert set(on_disk) == {"static_strict"}
    assert on_disk["static_strict"] == result["summary"]["static_strict"]
    check_pybullet_summary(on_disk["static_strict"], "TaskStack/ReachGazeAvoid-v0")
    res = result["results"]["static_strict"]
    assert len(res.t) == on_disk["static_strict"]["steps"] + 1  # the reset observation and one per env step
    assert any(m == "detour" for m in res.router_mode)  # shaded in the figures


def test_pybullet_moving_strict_episode_succeeds_and_writes_a_gif(tmp_path):
    """The moving panel (ReachGazeAvoidMoving-v0) with --gif: the same semantics, and an animated GIF."""
    pytest.importorskip("pybullet")
    from PIL import Image

    demo = load_demo()
    result = demo.main(["--sim", "pybullet", "--out", str(tmp_path), "--variant", "moving_strict", "--no-plots",
                        "--gif"])
    s = json.loads((tmp_path / "summary.json").read_text())["moving_strict"]
    check_pybullet_summary(s, "TaskStack/ReachGazeAvoidMoving-v0")
    assert result["summary"]["moving_strict"] == s
    with Image.open(tmp_path / "moving_strict.gif") as gif:
        assert gif.n_frames > 5  # reset frame + one per env step (Pillow may merge identical ones)
        assert gif.size == (320, 240)


def test_pybullet_demo_runs_on_the_ur5_and_the_kinematic_one_refuses_it(tmp_path):
    """--robot ur5 --sim pybullet: the same success and d_s semantics on the UR5's avoid scene."""
    pytest.importorskip("pybullet")
    demo = load_demo()
    result = demo.main(["--sim", "pybullet", "--robot", "ur5", "--out", str(tmp_path), "--variant", "static_soft",
                        "--no-plots"])
    check_pybullet_summary(result["summary"]["static_soft"], "TaskStack/ReachGazeAvoid-v0")
    assert result["summary"]["static_soft"]["robot"] == "ur5"
    with pytest.raises(SystemExit):
        demo.main(["--sim", "kinematic", "--robot", "ur5", "--out", str(tmp_path)])
