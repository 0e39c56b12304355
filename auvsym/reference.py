"""Reference trajectories ``eta1d(t)``, ``eta2d(t)`` (section 2.2 of the paper).

A scenario gives each component as an expression of ``t`` (a string). Strings
are parsed by a whitelist walker over Python's ``ast`` into CasADi: numbers,
``t``, ``pi``, ``e``, ``+ - * / **`` and the functions in `FUNCTIONS`.
Nothing is ever passed to ``eval``. Derivatives come from CasADi
(``ca.jacobian`` in ``t``), never from the user.
"""

import ast
import dataclasses
import functools
import math

import casadi as ca
import numpy as np

from .errors import ExpressionError
from .validation import short_repr

__all__ = ["FUNCTIONS", "parse_expression", "Reference"]

#: Whitelisted functions: name -> (arity, CasADi implementation).
FUNCTIONS = {
    "sin": (1, ca.sin), "cos": (1, ca.cos), "tan": (1, ca.tan),
    "asin": (1, ca.asin), "acos": (1, ca.acos), "atan": (1, ca.atan),
    "atan2": (2, ca.atan2), "sinh": (1, ca.sinh), "cosh": (1, ca.cosh),
    "tanh": (1, ca.tanh), "exp": (1, ca.exp), "log": (1, ca.log),
    "sqrt": (1, ca.sqrt), "abs": (1, ca.fabs), "sign": (1, ca.sign),
    "min": (2, ca.fmin), "max": (2, ca.fmax),
}
_CONSTANTS = {"pi": np.pi, "e": np.e}
_BINOPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
           ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b,
           ast.Pow: lambda a, b: a ** b}
_MAX_LENGTH = 2000
#: Deepest nesting of an expression's syntax tree (each operator, call or
#: sign is a level); deeper ones are refused before any recursion limit.
_MAX_DEPTH = 200


def parse_expression(text, t):
    """Parse ``text`` into a CasADi expression of the symbol ``t``.

    Parameters
    ----------
    text : str
        E.g. ``"40*sin(0.025*t)"``.
    t : casadi.SX
        The time symbol.

    Returns
    -------
    casadi.SX

    Raises
    ------
    ExpressionError
        On a syntax error or anything outside the whitelist grammar.
    """
    if not isinstance(text, str):
        raise ExpressionError(f"expected a string, got {type(text).__name__}")
    if len(text) > _MAX_LENGTH:
        raise ExpressionError(f"expression longer than {_MAX_LENGTH} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"syntax error: {exc.msg}") from None
    except (RecursionError, MemoryError, ValueError):
        raise ExpressionError(f"nested deeper than {_MAX_DEPTH} levels") from None
    return _walk(tree.body, t, 0)


def _walk(node, t, depth):
    if depth > _MAX_DEPTH:
        raise ExpressionError(f"nested deeper than {_MAX_DEPTH} levels")
    depth += 1
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise ExpressionError(f"constant {short_repr(node.value, 60)} is not a real number")
        try:
            value = float(node.value)
        except OverflowError:
            value = float("inf")
        if not math.isfinite(value):
            raise ExpressionError(f"constant {short_repr(node.value, 60)} is not a finite double")
        return ca.SX(value)
    if isinstance(node, ast.Name):
        if node.id == "t":
            return t
        if node.id in _CONSTANTS:
            return ca.SX(_CONSTANTS[node.id])
        raise ExpressionError(f"unknown name {node.id!r} (allowed: t, pi, e and functions "
                              f"{', '.join(sorted(FUNCTIONS))})")
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_walk(node.left, t, depth), _walk(node.right, t, depth))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
        operand = _walk(node.operand, t, depth)
        return -operand if isinstance(node.op, ast.USub) else operand
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            name = node.func.id if isinstance(node.func, ast.Name) else type(node.func).__name__
            raise ExpressionError(f"call of {short_repr(name, 60)} is not allowed (allowed functions: "
                                  f"{', '.join(sorted(FUNCTIONS))})")
        arity, fn = FUNCTIONS[node.func.id]
        if node.keywords or len(node.args) != arity:
            raise ExpressionError(f"{node.func.id}() takes {arity} positional argument(s)")
        return fn(*[_walk(a, t, depth) for a in node.args])
    raise ExpressionError(f"{type(node).__name__} is not allowed in an expression "
                          f"(only numbers, t, pi, e, + - * / ** and whitelisted functions)")


@dataclasses.dataclass(frozen=True)
class Reference:
    """Desired position ``eta1d(t)`` and attitude ``eta2d(t)`` as expressions.

    Parameters
    ----------
    position : tuple of 3 str
        ``[x_d, y_d, z_d]`` as expressions of ``t`` (m).
    attitude : tuple of 3 str
        ``[phi_d, theta_d, psi_d]`` as expressions of ``t`` (rad); shared by
        all agents (the paper allows per-agent ``eta2id``; SPEC's schema gives
        one).
    """

    position: tuple
    attitude: tuple

    @functools.cached_property
    def function(self):
        """``ca.Function`` ``reference(t) -> (ref, att_ref)``.

        ``ref = [eta1d, eta1d_dot, eta1d_ddot]`` (9) and
        ``att_ref = [eta2d, eta2d_dot, eta2d_ddot]`` (9), the layout of the
        controller inputs (SPEC section 6). Derivatives by ``ca.jacobian``.
        """
        t = ca.SX.sym("t")
        out = []
        for exprs in (self.position, self.attitude):
            p = ca.vertcat(*[parse_expression(s, t) for s in exprs])
            dp = ca.jacobian(p, t)
            ddp = ca.jacobian(dp, t)
            out.append(ca.vertcat(p, dp, ddp))
        return ca.Function("reference", [t], out, ["t"], ["ref", "att_ref"])

    def evaluate(self, t):
        """Evaluate on times ``t`` (shape (N,)); returns ``(ref, att_ref)``,
        each ``numpy.ndarray`` of shape (N, 9)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        ref, att = self.function.map(t.size)(t.reshape(1, -1))
        return np.asarray(ref).T, np.asarray(att).T
