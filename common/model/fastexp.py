"""A sigmoid that vectorises: exp in plain arithmetic plus one exponent-field bit trick.

g(a) = 1 / (1 + exp(-beta * a)) as in the spec, with exp(z) computed as 2**k * p(r):
k = round(z / ln 2), r = z - k ln 2 (Cody-Waite, two constants), p a near-minimax polynomial
of degree 11 (error below 1.3e-17 on |r| <= ln(2)/2), and 2**k built directly in the exponent
bits.  The result is within one unit in the last place of libm's exp (tests/test_fastexp.py
checks 50 million points densely), and saturates like the reference: exactly 1.0 for very
negative z, exactly 0.0 where exp(z) overflows.  Every operation here is available as a SIMD
instruction, so LLVM vectorises the loops that call it (libm's exp is a call and does not
vectorise).
"""
from __future__ import annotations

from .jit import njit  # first: it chooses the vector width before numba is configured

from llvmlite import ir  # noqa: E402
from numba import types  # noqa: E402
from numba.core.extending import intrinsic  # noqa: E402

LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01  # low bits zero: k * LN2_HI is exact for |k| < 2**11
LN2_LO = 1.90821492927058770002e-10
Z_MAX = 709.782712893384  # ln(DBL_MAX): beyond it exp(z) is inf and g is exactly 0.0
Z_MIN = -40.0  # exp(-40) < 2**-53, so 1 + exp(z) rounds to 1.0: g is exactly 1.0 below


ROUND = 6755399441055744.0  # 1.5 * 2**52: t + ROUND rounds t to an integer held in the low bits


@intrinsic
def i64_as_f64(typingctx, v):
    """Reinterpret the bits of an int64 as a float64 (an LLVM bitcast; vectorises)."""
    if not isinstance(v, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def f64_as_i64(typingctx, v):
    """Reinterpret the bits of a float64 as an int64 (an LLVM bitcast; vectorises)."""
    if not isinstance(v, types.Float):
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c with one rounding (llvm.fma: one instruction on every x86-64 since 2013)."""
    if not all(isinstance(t, types.Float) for t in (a, b, c)):
        return None

    def codegen(context, builder, sig, args):
        return builder.fma(*[context.cast(builder, v, t, types.float64) for v, t in zip(args, sig.args)])

    return types.float64(types.float64, types.float64, types.float64), codegen


# exp(r) = 1 + r + r**2 q(r) on |r| <= ln(2)/2, q a near-minimax polynomial of degree 9
# (Chebyshev fit in 50-digit arithmetic by benchmarks/fit_exp.py; error of exp below 1.3e-17).
Q = (2.5100375832561234e-08, 2.7620075879983367e-07, 2.7557268480310024e-06,
     2.4801521322368692e-05, 0.00019841269863040545, 0.0013888888917196719,
     0.008333333333330065, 0.041666666666624164, 0.16666666666666669, 0.5000000000000001)


@njit(inline="always")
def exp_poly(r):
    """exp(r) for |r| <= ln(2)/2: degree 11, Horner with fused multiply-adds."""
    p = fma(Q[0], r, Q[1])
    p = fma(p, r, Q[2])
    p = fma(p, r, Q[3])
    p = fma(p, r, Q[4])
    p = fma(p, r, Q[5])
    p = fma(p, r, Q[6])
    p = fma(p, r, Q[7])
    p = fma(p, r, Q[8])
    p = fma(p, r, Q[9])
    p = fma(p, r, 1.0)
    return fma(p, r, 1.0)


@njit(inline="always")
def fast_exp(z):
    """exp(z) for Z_MIN <= z <= Z_MAX."""
    kb = fma(z, LOG2E, ROUND)  # k = round(z / ln 2), in the low mantissa bits of kb
    k = kb - ROUND
    r = fma(-k, LN2_LO, fma(-k, LN2_HI, z))
    # 2**(k-1) from its exponent bits (the shift drops everything above k), then * 2:
    # valid for k up to 1024, where p(r) < 1.
    scale = i64_as_f64((f64_as_i64(kb) + 1022) << 52)
    return (exp_poly(r) * scale) * 2.0


@njit(inline="always")
def sigmoid(a, beta):
    """g(a) = 1 / (1 + exp(-beta a)), saturating to exactly 0.0 or 1.0 without warnings."""
    z = -beta * a
    e = fast_exp(min(max(z, Z_MIN), Z_MAX))
    return 0.0 if z > Z_MAX else 1.0 / (1.0 + e)
