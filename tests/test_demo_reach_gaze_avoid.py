"""The scripted reach + gaze + avoidance demo (kinematic simulation) meets d_s and its goals in every variant."""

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


def test_pybullet_variant_tracks_the_qp_and_keeps_the_safety_distance(tmp_path):
    """--sim pybullet: the same controller from the measured PyBullet state, computed torque at 1 kHz.

    The static strict variant still reaches and looks while keeping d_s − 5 mm, and the joints
    track the QP's integrated references within 0.01 rad.
    """
    pytest.importorskip("pybullet")
    demo = load_demo()
    result = demo.main(["--sim", "pybullet", "--out", str(tmp_path), "--variant", "static_strict", "--no-plots"])
    s = result["summary"]["static_strict"]
    assert s["min_distance_m"] >= s["safety_distance_m"] - 0.005
    assert s["final_reach_error_m"] < 0.01
    assert s["final_gaze_error_deg"] < 1.0
    assert s["solver_failures"] == 0
    assert s["joint_tracking_error_rad"] < 0.01
