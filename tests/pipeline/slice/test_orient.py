"""Orientation: theta and the flow direction from the mean velocity; the rotation into flow axes."""
import math

import numpy as np
import pytest

from pipeline.slice.orient import orientation, to_flow, velocity_to_flow


@pytest.mark.parametrize("theta, direction", [(35.0, 1), (35.0, -1), (12.5, 1), (50.0, -1)])
def test_theta_and_direction_from_mean_velocity(theta, direction):
    rng = np.random.default_rng(3)
    speed = rng.uniform(0.1, 5.0, 2000)  # px/frame, very different from layer to layer
    th = math.radians(theta)
    vx = direction * speed * math.cos(th) + rng.normal(0, 0.05, speed.size)
    vy = speed * math.sin(th) + rng.normal(0, 0.05, speed.size)  # image y is down: downhill is +y
    o = orientation(vx, vy, np.full(speed.size, 8))
    assert o.flow_direction == direction
    assert abs(o.theta_deg - theta) < 3 * o.theta_deg_ci95 / 1.96 + 1e-9
    assert o.theta_deg_ci95 < 0.1  # the spread of speeds along the flow does not widen the interval
    # in flow coordinates the velocity runs along +x with no z component
    ux, uz = velocity_to_flow(vx, vy, o, 0.2, 1000.0)
    assert np.all(ux > 0) and abs(np.mean(uz)) < 1.0


def test_flow_axes_are_a_rotation_with_z_out_of_the_pile():
    o = orientation(np.array([1.0]), np.array([math.tan(math.radians(30))]), np.array([1]))
    x, z = to_flow(np.array([0.0, 10.0, 0.0]), np.array([0.0, 0.0, -10.0]), o, 1.0)
    # distances are kept; a point straight up in the image has z > 0
    assert np.isclose(math.hypot(x[1] - x[0], z[1] - z[0]), 10.0)
    assert z[2] > 0 and np.isclose(z[2], 10 * math.cos(math.radians(30)))
