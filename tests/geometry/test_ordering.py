"""Z-order of a cloud: codes equal a bit-by-bit reference, the order is a permutation that keeps
neighbours near, and it does not move with the cloud."""

import numpy as np
import pytest

from adafit.geometry.ordering import morton_codes, spatial_order


def _naive_code(cell):
    code = 0
    for b in range(21):
        for axis in range(3):
            code |= ((int(cell[axis]) >> b) & 1) << (3 * b + axis)
    return code


def test_morton_codes_equal_a_bit_by_bit_reference(rng):
    pts = rng.uniform(-3, 5, size=(200, 3))
    for bits in (1, 4, 10, 21):
        lo, extent = pts.min(0), np.ptp(pts, 0).max()
        cells = np.clip(np.floor((pts - lo) * ((2**bits - 1) / extent)), 0, 2**bits - 1).astype(np.int64)
        want = [_naive_code(c) for c in cells]
        assert [int(c) for c in morton_codes(pts, bits=bits)] == want


def test_spatial_order_is_a_local_permutation(rng):
    pts = rng.uniform(size=(5000, 3))
    order = spatial_order(pts)
    assert order.dtype == np.int64 and np.array_equal(np.sort(order), np.arange(len(pts)))
    step = np.linalg.norm(np.diff(pts[order], axis=0), axis=1)
    random_step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.median(step) < 0.2 * np.median(random_step)


def test_spatial_order_ignores_where_the_cloud_is(rng):
    pts = rng.uniform(size=(1000, 3))
    assert np.array_equal(spatial_order(pts), spatial_order(pts * 3.0 + 1e6))
    assert np.array_equal(spatial_order(np.zeros((4, 3))), np.arange(4))  # one cell: the input order


@pytest.mark.parametrize("bits", [0, 22, 2.5])
def test_bad_bits(bits):
    with pytest.raises(ValueError, match="1 <= bits <= 21"):
        morton_codes(np.zeros((3, 3)), bits=bits)
