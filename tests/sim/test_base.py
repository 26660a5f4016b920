"""Action parsing and the heading <-> quaternion convention."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navmem.errors import NavmemError
from navmem.sim.base import Action, forward_vector, heading_to_quaternion, quaternion_to_heading


@pytest.mark.parametrize("value, expected", [(0, Action.STOP), ("move_forward", Action.MOVE_FORWARD),
                                             ("TURN_LEFT", Action.TURN_LEFT), (np.int64(3), Action.TURN_RIGHT)])
def test_action_parse(value, expected):
    assert Action.parse(value) is expected


@pytest.mark.parametrize("value", [7, -1, "jump", None, 1.5, True])
def test_unknown_action(value):
    with pytest.raises(NavmemError, match="unknown action"):
        Action.parse(value)


@pytest.mark.parametrize("heading", [0.0, 0.3, -2.0, math.pi / 2, 3.0])
def test_quaternion_round_trip(heading):
    back = quaternion_to_heading(heading_to_quaternion(heading))
    assert math.isclose(math.cos(back), math.cos(heading), abs_tol=1e-12)
    assert math.isclose(math.sin(back), math.sin(heading), abs_tol=1e-12)


def test_forward_vector_habitat_convention():
    # Heading 0 looks along -z; a quarter turn left looks along -x.
    assert np.allclose(forward_vector(0.0), [0, 0, -1])
    assert np.allclose(forward_vector(math.pi / 2), [-1, 0, 0])
    # The quaternion rotates (0, 0, -1) to the same forward vector (rotation about +y).
    x, y, z, w = heading_to_quaternion(math.pi / 2)
    rotated_z = -(1 - 2 * (x * x + y * y))
    rotated_x = -(2 * (x * z + w * y))
    assert np.allclose([rotated_x, rotated_z], [-1, 0], atol=1e-12)


def test_non_yaw_quaternion_rejected():
    with pytest.raises(NavmemError, match="about the y axis"):
        quaternion_to_heading((0.7071, 0.0, 0.0, 0.7071))
