"""Derive the coefficients Q of fastexp.exp_poly: exp(r) = 1 + r + r**2 q(r) on |r| <= ln(2)/2,
q a Chebyshev fit of degree 9 in 50-digit arithmetic.  A developer's tool: it needs mpmath (not
a dependency of the system: run it where mpmath is installed, `python benchmarks/fit_exp.py`),
prints Q and the error bound quoted in common/model/fastexp.py."""
from __future__ import annotations


def fit(degree: int = 9, digits: int = 50):
    import mpmath as mp

    mp.mp.dps = digits
    a = mp.log(2) / 2

    def q(r):
        return mp.mpf(1) / 2 + r / 6 + r * r / 24 if abs(r) < mp.mpf("1e-10") else (mp.exp(r) - 1 - r) / r**2

    coeffs, err = mp.chebyfit(q, [-a, a], degree + 1, error=True, asc=True)
    return [float(c) for c in reversed(coeffs)], float(err * a * a)  # highest power first, for Horner


if __name__ == "__main__":
    coeffs, err = fit()
    print("Q = (" + ", ".join(repr(c) for c in coeffs) + ")")
    print(f"error of exp(r) below {err:.3g} on |r| <= ln(2)/2")
