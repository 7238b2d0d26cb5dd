"""The vectorisable sigmoid: accurate to a few ulp and saturating quietly like the reference."""
import math
import warnings

import numpy as np
from numba import njit

import reference as ref
from common.model.fastexp import Z_MAX, Z_MIN, fast_exp, sigmoid


@njit
def _sig(a, out):
    for i in range(a.size):
        out[i] = sigmoid(a[i], 1.0)


@njit
def _exp(z, out):
    for i in range(z.size):
        out[i] = fast_exp(z[i])


@njit
def _worst_ulp(z0, z1, n):
    """Largest |fast_exp(z) - exp(z)| in units of exp(z)'s last place, over n evenly spaced z."""
    worst = 0.0
    h = (z1 - z0) / n
    for i in range(n + 1):
        z = z0 + i * h
        f, e = fast_exp(z), np.exp(z)
        if f != e:
            worst = max(worst, abs(f - e) / np.spacing(e))
    return worst


def test_exp_within_one_ulp_of_libm():
    """Densely over the whole range the network reaches (the sigmoid clamps z to
    [Z_MIN, Z_MAX]): 40 million evenly spaced points (about every 2e-5, so every reduction
    interval k is crossed thousands of times), a finer grid around 0, and random points."""
    assert _worst_ulp(Z_MIN, Z_MAX, 40_000_000) <= 1.0
    assert _worst_ulp(-1.0, 1.0, 10_000_000) <= 1.0
    rng = np.random.default_rng(1)
    z = np.concatenate([rng.uniform(-40, 40, 200_000), rng.uniform(-40, 709.78, 100_000)])
    out = np.empty_like(z)
    _exp(z, out)
    ref_ = np.array([math.exp(v) for v in z])  # libm, as the reference calls it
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


def test_the_exp_coefficients_are_the_fit_they_are_said_to_be():
    """fastexp.Q is what benchmarks/fit_exp.py derives (Chebyshev, 50 digits), and the error
    bound the docs quote holds for it."""
    import importlib.util

    from common.model import fastexp
    from helpers import ROOT

    spec = importlib.util.spec_from_file_location("fit_exp", ROOT / "benchmarks" / "fit_exp.py")
    fit_exp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fit_exp)
    coeffs, err = fit_exp.fit()
    assert tuple(coeffs) == fastexp.Q and err < 1.3e-17
