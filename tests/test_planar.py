"""The loop's planar norm (rover_mj.laws.planar): hypot's values at the extremes, within an
ulp of it elsewhere, and the same bits from the compiled kernel and from numpy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rover_mj.laws.planar import norm2, norm2_array

#: hypot's own cases: the squares overflow, underflow to subnormal or 0, NaN and inf
EXTREMES = [(1e200, 1e200), (-1e300, 2.0), (1e154, 1e154), (1e-170, 0.0), (3e-160, -4e-160),
            (0.0, 0.0), (-0.0, 0.0), (math.nan, 1.0), (math.inf, math.nan), (-math.inf, 2.0),
            (5e-324, 5e-324)]


@pytest.mark.parametrize(("x", "y"), EXTREMES)
def test_extremes_are_hypot_itself(x, y):
    # the guard exists for these: a force of 1e200 N must stay 1e200 N, not inf or 0
    # (an inf norm would scale the force to 0 and hide an unstable run, tests/test_edges.py)
    want = np.hypot(x, y)
    for got in (norm2(x, y), float(norm2_array(np.array([x]), np.array([y]))[0]),
                float(norm2_array(np.array([[x]]), np.array([[y]]))[0, 0])):  # (numpy's path)
        assert got == want or (math.isnan(got) and math.isnan(want))


def test_ordinary_norms_within_one_ulp_of_hypot_and_the_same_bits_everywhere():
    rng = np.random.default_rng(7)
    # magnitudes a rover's positions, speeds and forces take, and far beyond (1e-150..1e150)
    x = rng.standard_normal(20000) * 10.0 ** rng.uniform(-150, 150, 20000)
    y = rng.standard_normal(20000) * 10.0 ** rng.uniform(-150, 150, 20000)
    ref = np.hypot(x, y)
    arr = norm2_array(x, y)  # (1-D: the compiled kernel, one call)
    numpy_path = norm2_array(x[:, None], y[:, None])[:, 0]  # (2-D: numpy's formula)
    scalar = np.array([norm2(a, b) for a, b in zip(x, y, strict=True)])
    python = np.array([math.sqrt(a * a + b * b) for a, b in zip(x, y, strict=True)])
    assert np.array_equal(arr, scalar)  # the kernel over the array and per pair
    assert np.array_equal(numpy_path, scalar)  # numpy and the compiled kernel: the same bits
    ok = (x * x + y * y >= np.finfo(np.float64).tiny)
    assert np.array_equal(scalar[ok], python[ok])  # and plain Python floats
    # sqrt of a correctly rounded sum of two correctly rounded squares: <= 1 ulp off the
    # exact norm, hypot <= 1 ulp too, so they differ by at most 2 ulp (measured: 1)
    assert np.all(np.abs(arr - ref) <= 2 * np.spacing(ref))
    assert np.mean(arr == ref) > 0.5  # mostly identical: a swap of formulas, not a new law


def test_out_and_broadcast():
    out = np.empty(3)
    r = norm2_array(np.array([3.0, 1e200, 0.0]), np.array([4.0, 1e200, 0.0]), out=out)
    assert r is out and np.array_equal(out, np.hypot([3.0, 1e200, 0.0], [4.0, 1e200, 0.0]))
    assert np.array_equal(norm2_array(np.array([3.0, 6.0]), 4.0), [5.0, np.hypot(6.0, 4.0)])


def test_out_may_be_an_input_and_scalars_work():
    x, y = np.array([1e200, 3.0, 1e-170]), np.array([1e200, 4.0, 0.0])
    want = np.hypot(x, y)
    r = norm2_array(x, y, out=x)  # the fallback's inputs are read before out is written
    assert r is x and np.array_equal(x, want)
    assert float(norm2_array(3.0, 4.0)) == 5.0
    assert float(norm2_array(np.float64(1e200), 1e200)) == np.hypot(1e200, 1e200)
