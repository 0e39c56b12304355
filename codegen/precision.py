"""The controller's floating-point precision: CasADi's C rewritten to single.

CasADi's ``casadi_real = float`` option changes the type of every variable
but leaves the arithmetic in double: the generated code still calls
``tanh``, ``exp``, ``fabs`` (the double functions) and writes its constants
as double literals, so on an FPU without double support (a Cortex-M4F) every
call and every constant runs in software double. `to_single` rewrites that
C token by token: each C99 math function becomes its float form (``tanhf``,
``expf``, ``fabsf``) and each floating literal gets the ``f`` suffix. Comments,
string literals and preprocessor lines are left alone, and a constant that
float cannot hold (it overflows, or rounds to zero) is refused instead of
silently changed. The result is clean under `SINGLE_FLAGS`, which a test
proves by compiling it.
"""

import enum
import re

import numpy as np

from auvsym.errors import AuvsymError

__all__ = ["Precision", "SinglePrecisionError", "to_single", "SINGLE_FLAGS", "MATH_FUNCTIONS"]


class Precision(enum.StrEnum):
    """The C type of the controller's reals."""

    DOUBLE = "double"  #: C ``double``: bit for bit the CasADi virtual machine (SPEC section 10)
    SINGLE = "single"  #: C ``float`` throughout, its math functions the float forms

    @property
    def c_type(self):
        return "double" if self is Precision.DOUBLE else "float"

    @property
    def suffix(self):
        """The suffix of a floating literal and of a math function's name."""
        return "" if self is Precision.DOUBLE else "f"

    @property
    def digits(self):
        """Significant decimal digits that round-trip a value of this type."""
        return 17 if self is Precision.DOUBLE else 9


class SinglePrecisionError(AuvsymError):
    """Generated C that cannot be turned into single precision faithfully."""


#: The warnings that prove no double arithmetic is left (a promotion to
#: double, a conversion that changes a value), on top of the strict flags.
SINGLE_FLAGS = ["-Wdouble-promotion", "-Wfloat-conversion", "-Wconversion"]

#: C99's <math.h> functions of a double that have a float form named with ``f``.
MATH_FUNCTIONS = frozenset("""
acos acosh asin asinh atan atan2 atanh cbrt ceil copysign cos cosh erf erfc exp exp2 expm1 fabs fdim floor
fma fmax fmin fmod hypot lgamma log log10 log1p log2 logb nearbyint nextafter pow remainder rint round sin
sinh sqrt tan tanh tgamma trunc
""".split())

# One alternation, tried in order at each position: a comment, a string or
# character literal, a preprocessor line, a floating literal, an identifier,
# then any other character. A floating literal has a point or an exponent
# (C99 6.4.4.2, decimal form); an integer literal is not touched.
_TOKENS = re.compile(r"""
    (?P<comment>/\*.*?\*/|//[^\n]*)
  | (?P<string>"(?:\\.|[^"\\\n])*"|'(?:\\.|[^'\\\n])*')
  | (?P<directive>^[ \t]*\#(?:[^\n]*\\\n)*[^\n]*)
  | (?P<float>(?<![\w.])(?:\d+\.\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?P<fsuffix>[fFlL]?)(?![\w.]))
  | (?P<ident>[A-Za-z_]\w*)
  | (?P<other>.)
""", re.VERBOSE | re.DOTALL | re.MULTILINE)


def _float_literal(text, line):
    value = float(text)
    with np.errstate(over="ignore"):
        single = np.float32(value)
    if not np.isfinite(single) or (value != 0.0 and single == 0.0):
        raise SinglePrecisionError(f"generated C line {line}: the constant {text} is outside the range of "
                                   f"float (it would become {float(single)!r}); it cannot run in single precision")
    return text + "f"


def to_single(c_text):
    """`c_text` (CasADi-generated C, or auvsym's own) in single precision.

    The text must already declare its reals as ``float`` (CasADi's
    ``casadi_real`` option); this changes the arithmetic: math calls to their
    float forms, floating literals to float literals. An identifier that is a
    math function's name but not called (``&exp``) is renamed too, which is
    what a float program means by it.

    Raises
    ------
    SinglePrecisionError
        A constant out of float's range, or a literal that already carries
        a long-double suffix.
    """
    out, line = [], 1
    for m in _TOKENS.finditer(c_text):
        kind, text = m.lastgroup, m.group()
        if kind == "fsuffix":  # the float group's inner name can be the last one matched
            kind = "float"
        if kind == "float":
            literal, suffix = text[:len(text) - len(m.group("fsuffix"))], m.group("fsuffix")
            if suffix in ("l", "L"):
                raise SinglePrecisionError(f"generated C line {line}: long double literal {text}")
            out.append(text if suffix else _float_literal(literal, line))
        elif kind == "ident" and text in MATH_FUNCTIONS:
            out.append(text + "f")
        else:
            out.append(text)
        line += text.count("\n")
    return "".join(out)
