"""Reference expressions: safe parsing and CasADi derivatives."""

import casadi as ca
import numpy as np
import pytest

from auvsym.errors import ExpressionError
from auvsym.reference import Reference, parse_expression

T = np.linspace(0, 50, 11)


def test_helix_and_its_derivatives():
    r = Reference(("40*sin(0.025*t)", "40*(1-cos(0.025*t))", "0.05*t"), ("0", "0", "0.025*t"))
    ref, att = r.evaluate(T)
    w = 0.025
    np.testing.assert_allclose(ref[:, 0], 40 * np.sin(w * T), atol=1e-12)
    np.testing.assert_allclose(ref[:, 3], 40 * w * np.cos(w * T), atol=1e-12)
    np.testing.assert_allclose(ref[:, 4], 40 * w * np.sin(w * T), atol=1e-12)
    np.testing.assert_allclose(ref[:, 6], -40 * w ** 2 * np.sin(w * T), atol=1e-12)
    np.testing.assert_allclose(ref[:, 5], 0.05, atol=1e-15)
    np.testing.assert_allclose(ref[:, 8], 0, atol=1e-15)
    np.testing.assert_allclose(att[:, 2], w * T, atol=1e-12)
    np.testing.assert_allclose(att[:, 5], w, atol=1e-15)


@pytest.mark.parametrize("text,f", [
    ("2**3 - 1", lambda t: 7.0 + 0 * t),
    ("-t + +t*2", lambda t: t),
    ("exp(-t/10)*cos(pi*t)", lambda t: np.exp(-t / 10) * np.cos(np.pi * t)),
    ("sqrt(1+t**2) + log(1+t) + tanh(t) + atan(t) + abs(t-3)",
     lambda t: np.sqrt(1 + t ** 2) + np.log(1 + t) + np.tanh(t) + np.arctan(t) + np.abs(t - 3)),
    ("atan2(1, 1+t) + max(t, 2) + min(t, 2)", lambda t: np.arctan2(1, 1 + t) + np.maximum(t, 2) + np.minimum(t, 2)),
    ("e**1", lambda t: np.e + 0 * t),
])
def test_whitelist_functions_evaluate(text, f):
    t = ca.SX.sym("t")
    fn = ca.Function("f", [t], [parse_expression(text, t)])
    np.testing.assert_allclose([float(fn(x)) for x in T], f(T), rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("text", [
    "__import__('os').system('x')", "t.__class__", "open('f')", "(lambda: 1)()", "[1, 2]",
    "'a'", "x", "sin(t, 2)", "sin(x=t)", "2 if t else 3", "t and 1", "True", "1j",
    "t[0]", "t // 2", "t % 2", "t == 1", "eval('1')", "", "1 +", "sin",
    "globals()", "().__class__.__bases__[0]",
])
def test_unsafe_or_invalid_expressions_rejected(text):
    with pytest.raises(ExpressionError):
        parse_expression(text, ca.SX.sym("t"))
