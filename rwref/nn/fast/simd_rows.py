"""Short-row primitives for Numba kernels that vectorise: dot, AXPY, exp, finiteness.

Why this file exists: the world model's attention works on rows of d = 16
features. A Numba loop ``for f in range(d)`` with d = 16 known only at run time
is *not* vectorised by LLVM: its loop vectoriser picks 8 lanes x 4 interleaved
copies = 32 elements per vector iteration, so a 16-element loop always falls
through to the scalar remainder. (A compile-time 16 is fully unrolled first,
and Numba leaves LLVM's SLP vectoriser off, so that stays scalar too.)

The two intrinsics below emit the vector code directly in LLVM IR:

    dot_W(x, xo, y, yo)          = sum_{f < W} x[xo + f] * y[yo + f]
    axpy_W(alpha, x, xo, y, yo):   y[yo + f] += alpha * x[xo + f]   for f < W

for W = 16 and W = 8 lanes: one vector load per operand, a vector multiply
(and add), and for the dot a horizontal reduction ``llvm.vector.reduce.fadd``.
LLVM lowers a 16-lane float32 vector to one AVX-512 register or two AVX2 ones,
so the code is portable. ``row_dot`` and ``row_axpy`` cover any length d with
16-lane chunks, at most one 8-lane chunk, and a scalar remainder. The NumPy twin
of both is one line (``x[xo:xo+d] @ y[yo:yo+d]`` and ``y[yo:yo+d] += alpha *
x[xo:xo+d]``); ``tests/nn/fast/test_simd_rows.py`` ties them together.

Contract: x and y are 1-D C-contiguous arrays of one float dtype, and the
caller guarantees xo + d <= x.size and yo + d <= y.size: like any Numba
indexing, there is no bounds check.

Two more helpers for the same kernels: ``exp32_inplace``, a polynomial float32
exp that vectorises where a libm ``exp`` call per value cannot (twin: np.exp,
within 1 ulp), and ``count_finite``, a finiteness count that runs inside a
kernel over values it reads anyway (twin: np.isfinite(...).sum()).
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

__all__ = ["row_dot", "row_axpy", "exp32_inplace", "count_finite"]


def _vector_pointer(context, builder, array_type, array, offset, width):
    """A <width x dtype>* pointing at array.flat[offset] (unaligned is fine)."""
    data = context.make_array(array_type)(context, builder, array).data
    element = context.get_data_type(array_type.dtype)
    vector_type = ir.VectorType(element, width)
    pointer = builder.gep(data, [offset])
    return builder.bitcast(pointer, vector_type.as_pointer()), vector_type


def _check_operands(x, y):
    if not (isinstance(x, types.Array) and isinstance(y, types.Array)
            and x.ndim == 1 and y.ndim == 1 and x.dtype == y.dtype
            and x.dtype in (types.float32, types.float64)):
        raise numba.core.errors.TypingError(
            f"simd rows: need two 1-D float32/float64 arrays of one dtype, got {x} and {y}")


def _make_dot(width):
    @intrinsic
    def dot(typingctx, x, x_offset, y, y_offset):
        _check_operands(x, y)

        def codegen(context, builder, signature, args):
            xa, xo, ya, yo = args
            px, vector_type = _vector_pointer(context, builder, signature.args[0], xa, xo, width)
            py, _ = _vector_pointer(context, builder, signature.args[2], ya, yo, width)
            product = builder.fmul(builder.load(px, align=1), builder.load(py, align=1),
                                   flags=("fast",))
            suffix = "f32" if vector_type.element == ir.FloatType() else "f64"
            reduce = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(vector_type.element,
                                                [vector_type.element, vector_type]),
                f"llvm.vector.reduce.fadd.v{width}{suffix}")
            # "fast" lets the reduction run as a tree (log2(width) shuffles + adds)
            # instead of one add after another.
            return builder.call(reduce, [ir.Constant(vector_type.element, 0.0), product],
                                fastmath=("fast",))

        return x.dtype(x, x_offset, y, y_offset), codegen
    return dot


def _make_axpy(width):
    @intrinsic
    def axpy(typingctx, alpha, x, x_offset, y, y_offset):
        _check_operands(x, y)

        def codegen(context, builder, signature, args):
            al, xa, xo, ya, yo = args
            px, vector_type = _vector_pointer(context, builder, signature.args[1], xa, xo, width)
            py, _ = _vector_pointer(context, builder, signature.args[3], ya, yo, width)
            al = context.cast(builder, al, signature.args[0], signature.args[1].dtype)
            splat = ir.Constant(vector_type, ir.Undefined)
            for lane in range(width):
                splat = builder.insert_element(splat, al, ir.Constant(ir.IntType(32), lane))
            updated = builder.fadd(builder.load(py, align=1),
                                   builder.fmul(splat, builder.load(px, align=1), flags=("fast",)),
                                   flags=("fast",))
            builder.store(updated, py, align=1)
            return context.get_dummy_value()

        return types.void(alpha, x, x_offset, y, y_offset), codegen
    return axpy


def _make_python_twins(width):
    """With NUMBA_DISABLE_JIT=1 an intrinsic cannot run: the same operations in NumPy."""
    def dot(x, x_offset, y, y_offset):
        return (x[x_offset:x_offset + width] * y[y_offset:y_offset + width]).sum()

    def axpy(alpha, x, x_offset, y, y_offset):
        y[y_offset:y_offset + width] += x.dtype.type(alpha) * x[x_offset:x_offset + width]
    return dot, axpy


if numba.config.DISABLE_JIT:
    (_dot16, _axpy16), (_dot8, _axpy8) = _make_python_twins(16), _make_python_twins(8)
else:
    _dot16, _dot8 = _make_dot(16), _make_dot(8)
    _axpy16, _axpy8 = _make_axpy(16), _make_axpy(8)


@numba.njit
def _row_dot_any(x, x_offset, y, y_offset, d):
    # The first term starts the sum, so it has the arrays' dtype (a literal 0
    # would make a float32 sum float64).
    if d >= 16:
        total = _dot16(x, x_offset, y, y_offset)
        f = 16
    elif d >= 8:
        total = _dot8(x, x_offset, y, y_offset)
        f = 8
    else:
        total = x[x_offset] * y[y_offset]
        f = 1
    while f + 16 <= d:
        total += _dot16(x, x_offset + f, y, y_offset + f)
        f += 16
    if f + 8 <= d:
        total += _dot8(x, x_offset + f, y, y_offset + f)
        f += 8
    while f < d:
        total += x[x_offset + f] * y[y_offset + f]
        f += 1
    return total


@numba.njit
def _row_axpy_any(alpha, x, x_offset, y, y_offset, d):
    f = 0
    while f + 16 <= d:
        _axpy16(alpha, x, x_offset + f, y, y_offset + f)
        f += 16
    if f + 8 <= d:
        _axpy8(alpha, x, x_offset + f, y, y_offset + f)
        f += 8
    while f < d:
        y[y_offset + f] += alpha * x[x_offset + f]
        f += 1


# The two entry points are inlined into the kernels with only the d == 16 case
# (one vector, no loop) written out: with the general loops inlined as well the
# attention forward measured 25 % slower, though d == 16 never enters them.
@numba.njit(inline="always")
def row_dot(x, x_offset, y, y_offset, d):
    """sum_{f < d} x[x_offset + f] * y[y_offset + f] (16-lane, 8-lane, then scalar); d >= 1."""
    if d == 16:
        return _dot16(x, x_offset, y, y_offset)
    return _row_dot_any(x, x_offset, y, y_offset, d)


@numba.njit(inline="always")
def row_axpy(alpha, x, x_offset, y, y_offset, d):
    """y[y_offset + f] += alpha * x[x_offset + f] for f < d."""
    if d == 16:
        _axpy16(alpha, x, x_offset, y, y_offset)
    else:
        _row_axpy_any(alpha, x, x_offset, y, y_offset, d)


# ------------------------------------------------------------------ exp and finiteness
# exp(x) = 2^n * exp(r), n = round(x / ln 2), r = x - n ln 2 in [-ln2/2, ln2/2],
# with exp(r) by the degree-7 polynomial of Cephes' expf (Moshier) and 2^n written
# straight into the exponent bits. Unlike np.exp (a libm call per value) this
# is plain arithmetic, so LLVM vectorises the loop. Float32 only: its error is
# about 1 ulp, enough for float32 and far from float64's 1e-16.
# No "reassoc" here: it would let LLVM merge x - n C1 - n C2 into x - n (C1 + C2)
# and lose the split constant's extra bits.
_LN2_HI = 0.693359375          # ln 2 = _LN2_HI + _LN2_LO, _LN2_HI exact in 9 bits
_LN2_LO = -2.12194440e-4
_C0, _C1, _C2 = np.float32(1.9875691500e-4), np.float32(1.3981999507e-3), np.float32(8.3334519073e-3)
_C3, _C4, _C5 = np.float32(4.1665795894e-2), np.float32(1.6666665459e-1), np.float32(5.0000001201e-1)


@numba.njit(fastmath={"nsz", "contract", "arcp"})
def exp32_inplace(x, start, count, scratch):
    """x[i] = exp(x[i]) for start <= i < start + count, x float32.

    ``scratch`` is an int32 array of at least ``count`` entries (reused between
    calls to avoid an allocation). Inputs below -87.33 give exp(-87.33) ~ 1.2e-38
    instead of a denormal or 0; inputs above 88 give exp(88) ~ 1.65e38.
    """
    c0, c1, c2, c3, c4, c5 = _C0, _C1, _C2, _C3, _C4, _C5
    lo, hi = np.float32(-87.33654), np.float32(88.0)   # so that -126 <= n <= 127
    log2e, ln2_hi, ln2_lo = np.float32(1.44269504), np.float32(_LN2_HI), np.float32(_LN2_LO)
    half, one = np.float32(0.5), np.float32(1.0)
    # A slice, indexed by the loop counter: Numba then knows the index is >= 0 and
    # drops its negative-index wraparound test, which would block vectorisation.
    y = x[start:start + count]
    for j in range(count):
        v = min(max(y[j], lo), hi)
        n = np.floor(v * log2e + half)
        r = v - n * ln2_hi - n * ln2_lo
        p = ((((c0 * r + c1) * r + c2) * r + c3) * r + c4) * r + c5
        y[j] = p * r * r + r + one
        # the float 2^n has exponent field n + 127, sign and mantissa 0
        scratch[j] = (np.int32(n) + np.int32(127)) << np.int32(23)
    two_to_n = scratch.view(np.float32)
    for j in range(count):
        y[j] *= two_to_n[j]


@numba.njit
def count_finite(x, start, count):
    """How many of x[start : start + count] are finite (no fast-math: NaN and inf
    must compare as IEEE says, and the count is an integer sum, which vectorises)."""
    largest = np.finfo(x.dtype).max
    y = x[start:start + count]             # index >= 0: no wraparound test (see above)
    n = 0
    for i in range(count):
        n += abs(y[i]) <= largest          # False for NaN and +-inf
    return n
