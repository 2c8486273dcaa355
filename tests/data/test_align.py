import numpy as np
import pytest

from hannes_imitation.data.align import align, nearest_indices


def test_nearest_matches_brute_force_argmin():
    rng = np.random.default_rng(1)
    stream = np.sort(rng.uniform(0, 10, 300).round(2))  # rounding creates ties
    reference = rng.uniform(-1, 11, 500).round(3)
    brute = np.abs(reference[:, None] - stream[None, :]).argmin(axis=1)
    np.testing.assert_array_equal(nearest_indices(reference, stream), brute)


def test_hand_computed_alignment_with_tolerance():
    # Binary fractions (multiples of 1/64 s), so ties are exact.
    reference = np.array([0, 4, 8, 12, 30]) / 64
    stream = np.array([1, 3, 5, 10]) / 64
    # nearest: 0->0 (1), 4->1 (tie between 3 and 5: the earlier), 8->3 (10),
    #          12->3 (10, a duplicate), 30->3 (gap 20/64 > tolerance: dropped)
    result = align(reference, stream, tolerance=0.075)
    np.testing.assert_array_equal(result.keep, [True, True, True, True, False])
    np.testing.assert_array_equal(result.indices, [0, 1, 3, 3])
    assert (result.n_kept, result.n_duplicated, result.n_dropped) == (4, 1, 1)
    np.testing.assert_allclose(result.gaps, np.array([1, 1, 2, 2, 20]) / 64)


def test_tolerance_is_inclusive():
    result = align(np.array([0.0, 1.0]), np.array([0.05]), tolerance=0.05)
    np.testing.assert_array_equal(result.keep, [True, False])


def test_empty_stream_is_an_error():
    with pytest.raises(ValueError):
        nearest_indices(np.array([0.0]), np.array([]))
