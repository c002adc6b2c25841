import numpy as np

from conftest import CAMERA
from harvestbench.plan import Plan
from harvestbench.scene import Camera
from harvestbench.vlm.waypoint_lift import lift_plan, lift_point

CAM = Camera(**CAMERA)  # type: ignore[arg-type]


def test_lifting_moves_waypoints_onto_the_depth_reading_behind_the_surface() -> None:
    depth = np.full((480, 640), np.nan, np.float32)
    depth[200:280, 300:380] = 2.96  # a fruit's surface at 2.96 m
    p = (0.06, 4.0, 0.0)  # the model's guess: right direction, wrong depth
    q = lift_point(p, depth, CAM, radius_m=0.04)
    assert q[1] == np.float32(2.96) + 0.04
    # the same ray: the projection is unchanged
    assert CAM.project(q) == CAM.project(p)  # type: ignore[comparison-overlap]


def test_no_reading_keeps_the_waypoint_and_plan_structure_is_kept() -> None:
    depth = np.full((480, 640), np.nan, np.float32)
    plan = Plan(2, (((0.0, 3.0, 0.0),), ((0.5, 3.0, 0.1), (9.0, 3.0, 0.0))), None)
    lifted = lift_plan(plan, depth, CAM)
    assert lifted.waypoints == plan.waypoints  # nothing to lift onto
    depth[:] = 2.5
    lifted = lift_plan(plan, depth, CAM)
    assert [len(a) for a in lifted.waypoints] == [1, 2]
    assert lifted.waypoints[0][0][1] == np.float32(2.5) + 0.04
    assert lifted.waypoints[1][1] == (9.0, 3.0, 0.0)  # projects outside the image: kept
