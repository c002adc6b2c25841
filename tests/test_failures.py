"""Failure analysis on hand-built plans whose answers are known."""

from __future__ import annotations

from conftest import make_scene
from harvestbench.failures import FRUIT_CATEGORIES, WAYPOINT_CATEGORIES, breakdown
from harvestbench.plan import Plan as _Plan
from harvestbench.robot import RobotConfig

# Five fruit at 3 m depth, 0.75 m (150 px) apart along X; boxes from the projected sphere (8 px radius,
# grown half-size 20 px, "near" within 60 px); the workspace is X -1.6..1.6, Y 2.9..3.1, Z -0.1..0.1.
CENTERS = [(-1.5, 3.0, 0.0), (-0.75, 3.0, 0.0), (0.0, 3.0, 0.0), (0.75, 3.0, 0.0), (1.5, 3.0, 0.0)]
SCENE = make_scene(CENTERS)
R2 = RobotConfig.uniform(2)


def Plan(arms: list[list[tuple[float, float, float]]]) -> _Plan:
    return _Plan(len(arms), tuple(tuple(a) for a in arms))


def test_every_category_with_its_known_answer() -> None:
    plan = Plan(
        [
            [
                (-1.5, 3.0, 0.0),  # harvests fruit 0
                (-0.9, 3.6, 0.0),  # projects onto fruit 1 but 0.6 m too deep: depth error
                (-1.5, 3.05, 0.0),  # fruit 0 again: duplicate
                (0.9, 3.0, 0.0),  # right of arm 2's first waypoint (0.75): wrong arm
            ],
            [
                (0.75, 3.0, 0.0),  # harvests fruit 3
                (0.0, 2.0, 0.13),  # 1 m too near, 39 px above fruit 2 in the image: lateral error
                (1.7, 3.0, 1.6),  # far above everything, outside the workspace: unreachable
                (5.0, 3.0, 0.0),  # far right, off the image: unreachable
            ],
        ]
    )
    b = breakdown(SCENE, plan, R2)
    assert b.fruit == ("harvested", "depth error", "lateral error", "harvested", "missed")
    assert [c for _, c in b.waypoints] == [
        "harvested", "depth error", "duplicate", "wrong arm",
        "harvested", "lateral error", "unreachable", "unreachable",
    ]  # fmt: skip


def test_hallucinated_and_the_counts_add_up() -> None:
    plan = Plan([[(-1.5, 3.0, 0.0), (-0.375, 3.0, 0.05)], []])  # the second: in the workspace, 75 px from any fruit
    b = breakdown(SCENE, plan, R2)
    assert [c for _, c in b.waypoints] == ["harvested", "hallucinated"]
    assert b.fruit.count("missed") == 4
    for p in (plan, Plan([[], []]), Plan([[(0.0, 3.0, 0.0)] * 7, [(9.0, 9.0, 9.0)]])):
        b = breakdown(SCENE, p, R2)
        assert sum(b.fruit_counts().values()) == len(CENTERS)
        assert sum(b.waypoint_counts().values()) == sum(len(a) for a in p.waypoints)
        assert set(b.fruit) <= set(FRUIT_CATEGORIES) and set(b.waypoint_counts()) <= set(WAYPOINT_CATEGORIES)
