"""The vectorisable sigmoid: accurate to a few ulp and saturating quietly like the reference."""
import math
import warnings

import numpy as np
from numba import njit

import reference as ref
from common.model.fastexp import fast_exp, sigmoid


@njit
def _sig(a, out):
    for i in range(a.size):
        out[i] = sigmoid(a[i], 1.0)


@njit
def _exp(z, out):
    for i in range(z.size):
        out[i] = fast_exp(z[i])


def test_exp_within_one_ulp_of_libm():
    rng = np.random.default_rng(1)
    z = np.concatenate([rng.uniform(-40, 40, 200_000), rng.uniform(-40, 709.78, 100_000),
                        np.linspace(-40, 709.78, 10_001)])
    out = np.empty_like(z)
    _exp(z, out)
    ref_ = np.exp(z)
    assert (np.abs(out - ref_) <= np.spacing(ref_)).all()


def test_sigmoid_saturates_without_warnings_or_nans():
    a = np.array([1e6, -1e6, 1e308, -1e308, np.inf, -np.inf, 800.0, -800.0, 0.0, 40.0, -709.9])
    out = np.empty_like(a)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _sig(a, out)
    assert not np.isnan(out).any()
    assert out[0] == 1.0 and out[1] == 0.0 and out[2] == 1.0 and out[3] == 0.0
    assert out[4] == 1.0 and out[5] == 0.0 and out[8] == 0.5
    for v, got in zip(a, out):
        assert got == ref.sigmoid(float(v)) or abs(got - ref.sigmoid(float(v))) <= 4 * np.spacing(got)


def test_sigmoid_close_to_reference_everywhere():
    rng = np.random.default_rng(2)
    a = np.concatenate([rng.uniform(-60, 60, 100_000), rng.normal(0, 3, 100_000)])
    out = np.empty_like(a)
    _sig(a, out)
    exact = np.array([1.0 / (1.0 + math.exp(-v)) for v in a])
    assert (np.abs(out - exact) <= 4 * np.spacing(exact)).all()  # 1 ulp of exp, then 1 + e rounds
    assert (out == exact).mean() > 0.9
