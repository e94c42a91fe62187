"""The survey generator's truth: exact normals of the top surface and the distance to its creases."""

import math

import numpy as np
import pytest

from adafit.data.synthetic_survey import SurveyBlock


@pytest.fixture(scope="module")
def block():
    return SurveyBlock.make(160.0, seed=3)


def _differenced(blk, x, y, h=1e-4):
    gx = (blk.height(x + h, y)[0] - blk.height(x - h, y)[0]) / (2 * h)
    gy = (blk.height(x, y + h)[0] - blk.height(x, y - h)[0]) / (2 * h)
    n = np.column_stack([-gx, -gy, np.ones_like(gx)])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_normals_are_the_height_fields_away_from_creases(block):
    """Away from every crease (and off the crowns' rims, where the sphere turns vertical) the exact normals equal
    the central differences of the height field, on every class of surface."""
    rng = np.random.default_rng(0)
    x, y = rng.uniform(1, block.side - 1, (2, 40_000))
    _, cls = block.height(x, y)
    keep = block.crease_distance(x, y) > 0.05
    for cx, cy, _, rad in block.trees:  # the rims, where a difference straddles the crown's edge
        keep &= np.abs(np.hypot(x - cx, y - cy) - rad) > 0.05
    n = block.normals(x[keep], y[keep])
    ref = _differenced(block, x[keep], y[keep])
    assert set(np.unique(cls[keep])) == {1, 2, 5, 6}
    np.testing.assert_allclose(n, ref, atol=1e-5)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)


def test_a_gable_normal_is_its_roof_plane():
    """A gable of rise r over half-width w/2 slopes by atan(2r / w), away from its ridge on either side."""
    blk = SurveyBlock(side=100.0, seed=0, buildings=np.array([[50.0, 50.0, 20.0, 10.0, 0.0, 6.0, 3.0]]),
                      trees=np.zeros((0, 4)), cars=np.zeros((0, 5)))
    n = blk.normals(np.array([50.0, 50.0]), np.array([48.0, 52.0]))
    tilt = math.atan(3.0 / 5.0)
    np.testing.assert_allclose(n[0], [0.0, -math.sin(tilt), math.cos(tilt)], atol=1e-12)
    np.testing.assert_allclose(n[1], [0.0, math.sin(tilt), math.cos(tilt)], atol=1e-12)


def test_crease_distance_of_a_gable_and_a_car():
    """Outline and ridge distances in the object's own frame, inside and outside, and a car's outline."""
    blk = SurveyBlock(side=100.0, seed=0, buildings=np.array([[30.0, 30.0, 20.0, 10.0, math.pi / 2, 6.0, 3.0]]),
                      trees=np.zeros((0, 4)), cars=np.array([[70.0, 70.0, 4.5, 1.8, 0.0]]))
    # the building is turned 90 degrees: its length runs along y, its ridge is the line x = 30
    x = np.array([30.0, 33.0, 34.0, 40.0, 30.0, 70.0, 70.0, 80.0])
    y = np.array([30.0, 30.0, 45.0, 30.0, 43.0, 70.0, 71.0, 80.0])
    expect = [0.0, 2.0, math.hypot(0.0, 5.0), 5.0, 3.0, 0.9, 0.1, math.hypot(80 - 72.25, 80 - 70.9)]
    np.testing.assert_allclose(blk.crease_distance(x, y), expect, atol=1e-9)
    flat = SurveyBlock(side=100.0, seed=0, buildings=np.array([[30.0, 30.0, 20.0, 10.0, 0.0, 6.0, 0.0]]),
                       trees=np.zeros((0, 4)), cars=np.zeros((0, 5)))
    assert flat.crease_distance(np.array([30.0]), np.array([30.0]))[0] == pytest.approx(5.0)  # no ridge
