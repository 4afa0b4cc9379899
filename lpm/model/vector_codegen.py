"""CasADi SX functions as C that evaluates several of them at once, one per vector lane.

:func:`emit` turns the algorithm of an SX function (its instructions, after common
subexpressions are merged) into C statements on GCC vector-extension types (``lpm_v``: a vector
of ``LPM_LANES`` doubles; ``lpm_i``: the matching 64-bit integer masks), one static
single-assignment variable per instruction. Every operation is the one CasADi's virtual machine
performs, lane by lane: arithmetic is IEEE arithmetic (bit for bit equal when compiled with
``-ffp-contract=off``; a division by a power of two is the equal multiplication), comparisons
give 1 or 0, ``if_else_zero`` is a select, and functions without a vector form (pow, exp, ...)
call the C library once per lane. ``fmin`` and ``fmax`` are ``x < y ? x : y`` and
``x > y ? x : y`` (one instruction on x86, as CasADi's C89 code computes them): the VM's, C99's,
differ only where an operand is NaN (they return the other one). Instructions that do not
depend on the inputs marked as varying are emitted separately, so that a caller can compute
them once outside a loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca

# Vector expressions of the operations, on the names of their operands (x, y).
_ARITHMETIC = {
    ca.OP_ADD: "{x} + {y}",
    ca.OP_SUB: "{x} - {y}",
    ca.OP_MUL: "{x} * {y}",
    ca.OP_DIV: "{x} / {y}",
    ca.OP_NEG: "-{x}",
    ca.OP_SQ: "{x} * {x}",
    ca.OP_TWICE: "2.0 * {x}",
    ca.OP_INV: "1.0 / {x}",
    ca.OP_ASSIGN: "{x}",
    ca.OP_LT: "LPM_TRUTH({x} < {y})",
    ca.OP_LE: "LPM_TRUTH({x} <= {y})",
    ca.OP_EQ: "LPM_TRUTH({x} == {y})",
    ca.OP_NE: "LPM_TRUTH({x} != {y})",
    ca.OP_NOT: "LPM_TRUTH({x} == 0.0)",
    ca.OP_AND: "LPM_TRUTH(({x} != 0.0) & ({y} != 0.0))",
    ca.OP_OR: "LPM_TRUTH(({x} != 0.0) | ({y} != 0.0))",
    ca.OP_IF_ELSE_ZERO: "LPM_SELECT({x} != 0.0, {y}, LPM_ZERO)",
    ca.OP_FMIN: "LPM_MIN({x}, {y})",
    ca.OP_FMAX: "LPM_MAX({x}, {y})",
    ca.OP_FABS: "(lpm_v)((lpm_i){x} & LPM_MAGNITUDE)",
    ca.OP_SIGN: "LPM_SELECT({x} < 0.0, LPM_MINUS_ONE, LPM_SELECT({x} > 0.0, LPM_ONE, {x}))",
}
# Operations evaluated lane by lane by the C library: (function, number of operands).
_LIBRARY = {
    ca.OP_POW: ("lpm_pow", 2),
    ca.OP_CONSTPOW: ("lpm_pow", 2),
    ca.OP_SQRT: ("sqrt", 1),
    ca.OP_EXP: ("exp", 1),
    ca.OP_LOG: ("log", 1),
    ca.OP_SIN: ("sin", 1),
    ca.OP_COS: ("cos", 1),
    ca.OP_TAN: ("tan", 1),
    ca.OP_ASIN: ("asin", 1),
    ca.OP_ACOS: ("acos", 1),
    ca.OP_ATAN: ("atan", 1),
    ca.OP_SINH: ("sinh", 1),
    ca.OP_COSH: ("cosh", 1),
    ca.OP_TANH: ("tanh", 1),
    ca.OP_ASINH: ("asinh", 1),
    ca.OP_ACOSH: ("acosh", 1),
    ca.OP_ATANH: ("atanh", 1),
    ca.OP_ERF: ("erf", 1),
    ca.OP_FLOOR: ("floor", 1),
    ca.OP_CEIL: ("ceil", 1),
    ca.OP_LOG1P: ("log1p", 1),
    ca.OP_EXPM1: ("expm1", 1),
    ca.OP_ATAN2: ("atan2", 2),
    ca.OP_FMOD: ("fmod", 2),
    ca.OP_HYPOT: ("hypot", 2),
    ca.OP_COPYSIGN: ("copysign", 2),
}

PRELUDE = r"""
#include <math.h>
#include <string.h>
/* the processor's widest vector of doubles the compiler is told of */
#if defined(__AVX512F__)
#define LPM_LANES 8
#elif defined(__AVX__)
#define LPM_LANES 4
#else
#define LPM_LANES 2
#endif
typedef double lpm_v __attribute__((vector_size(8 * LPM_LANES)));
typedef long long lpm_i __attribute__((vector_size(8 * LPM_LANES)));
#define LPM_ZERO ((lpm_v){0})
#define LPM_ONE (LPM_ZERO + 1.0)
#define LPM_MINUS_ONE (LPM_ZERO - 1.0)
#define LPM_MAGNITUDE ((lpm_i){0} + 0x7fffffffffffffffLL)
/* 1.0 where a comparison's mask is set, else 0.0 */
#define LPM_TRUTH(mask) ((lpm_v)((lpm_i)LPM_ONE & (mask)))
/* the lanes of a where the mask is set, of b elsewhere */
#define LPM_SELECT(mask, a, b) ((lpm_v)(((lpm_i)(a) & (mask)) | ((lpm_i)(b) & ~(mask))))
/* pow(+0, y) is +0 for y > 0 (C99 F.9.4.4): without the call, which a rate that is
   zero over much of a crash would make at every step */
static double lpm_pow(double x, double y) {
  return x == 0.0 && !signbit(x) && y > 0.0 ? 0.0 : pow(x, y);
}
/* x < y ? x : y and x > y ? x : y, one instruction where the processor has it */
#if defined(__AVX512F__)
#include <immintrin.h>
#define LPM_MIN(x, y) ((lpm_v)_mm512_min_pd((__m512d)(x), (__m512d)(y)))
#define LPM_MAX(x, y) ((lpm_v)_mm512_max_pd((__m512d)(x), (__m512d)(y)))
#elif defined(__AVX__)
#include <immintrin.h>
#define LPM_MIN(x, y) ((lpm_v)_mm256_min_pd((__m256d)(x), (__m256d)(y)))
#define LPM_MAX(x, y) ((lpm_v)_mm256_max_pd((__m256d)(x), (__m256d)(y)))
#elif defined(__SSE2__)
#include <emmintrin.h>
#define LPM_MIN(x, y) ((lpm_v)_mm_min_pd((__m128d)(x), (__m128d)(y)))
#define LPM_MAX(x, y) ((lpm_v)_mm_max_pd((__m128d)(x), (__m128d)(y)))
#else
#define LPM_MIN(x, y) LPM_SELECT((x) < (y), x, y)
#define LPM_MAX(x, y) LPM_SELECT((x) > (y), x, y)
#endif
"""


@dataclass(frozen=True)
class Emitted:
    """C statements evaluating a function: ``hoisted`` those that do not depend on the
    varying inputs, ``body`` the others and the assignments of the outputs."""

    hoisted: list[str]
    body: list[str]


def emit(
    function: ca.Function,
    inputs: Sequence[Callable[[int], str]],
    outputs: Sequence[Callable[[int], str] | None],
    varying: Sequence[int] = (),
    prefix: str = "t",
    suffix: str = "",
) -> Emitted:
    """C statements evaluating an SX function on ``lpm_v`` vectors.

    Parameters
    ----------
    function : casadi.Function
        An SX function (dense inputs and outputs).
    inputs : sequence of callables
        For each input, the C expression (an ``lpm_v``) of its nonzero k.
    outputs : sequence of callables or None
        For each output, the C lvalue its nonzero k is assigned to; None for an output not
        needed (its instructions are left out).
    varying : sequence of int
        The inputs whose values change between evaluations.
    prefix, suffix : str
        Around the instruction's number, the name of the variable holding its result.

    Raises
    ------
    NotImplementedError
        For an operation without a vector form here.
    """
    symbols = function.sx_in()
    expressions = function.call(symbols)
    wanted = ca.cse([e for e, target in zip(expressions, outputs, strict=True) if target])
    targets = [target for target in outputs if target is not None]
    algorithm = ca.Function("emitted", symbols, wanted)
    names: dict[int, str] = {}  # work vector entry -> the C expression it holds
    moving: set[str] = set()
    constants: dict[str, float] = {}
    hoisted, body = [], []
    for k in range(algorithm.n_instructions()):
        op = algorithm.instruction_id(k)
        operands = algorithm.instruction_input(k)
        result = algorithm.instruction_output(k)
        if op == ca.OP_INPUT:
            index, nonzero = operands
            names[result[0]] = inputs[index](nonzero)
            if index in varying:
                moving.add(names[result[0]])
            continue
        if op == ca.OP_OUTPUT:
            index, nonzero = result
            body.append(f"{targets[index](nonzero)} = {names[operands[0]]};")
            continue
        name = f"{prefix}{k}{suffix}"
        arguments = [names[w] for w in operands] if op != ca.OP_CONST else []
        if op == ca.OP_CONST:
            constants[name] = algorithm.instruction_constant(k)
            statement = f"const lpm_v {name} = LPM_ZERO + {_literal(constants[name])};"
        elif op == ca.OP_DIV and _exact_reciprocal(constants.get(arguments[1])):
            # x / 2^k is x * 2^-k exactly, and a multiplication is far cheaper
            reciprocal = _literal(1.0 / constants[arguments[1]])
            statement = f"const lpm_v {name} = {arguments[0]} * {reciprocal};"
        else:
            statement = _statement(op, name, arguments)
        (body if any(a in moving for a in arguments) else hoisted).append(statement)
        if any(a in moving for a in arguments):
            moving.add(name)
        names[result[0]] = name
    return Emitted(hoisted, body)


def _exact_reciprocal(value: float | None) -> bool:
    """Whether 1 / value is exact and normal (value a power of two)."""
    if value is None or not math.isfinite(value) or value == 0:
        return False
    return math.frexp(value)[0] in (0.5, -0.5) and abs(1.0 / value) >= 2.0**-1022


def _literal(value: float) -> str:
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "HUGE_VAL" if value > 0 else "-HUGE_VAL"
    return repr(float(value))


def _statement(op: int, name: str, arguments: list[str]) -> str:
    symbols = dict(zip("xy", arguments, strict=False))
    if op in _ARITHMETIC:
        return f"const lpm_v {name} = {_ARITHMETIC[op].format(**symbols)};"
    if op in _LIBRARY:
        function, arity = _LIBRARY[op]
        lanes = ", ".join(f"{a}[lane]" for a in arguments[:arity])
        return (
            f"lpm_v {name}; {{ int lane; for (lane = 0; lane < LPM_LANES; ++lane) "
            f"{name}[lane] = {function}({lanes}); }}"
        )
    raise NotImplementedError(f"no vector form of the CasADi operation {op}")
