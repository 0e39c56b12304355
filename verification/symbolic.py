"""Exact (SymPy) view of a CasADi SX Function, for symbolic checks.

`to_sympy` replays the instruction list of an SX Function with SymPy
objects, so a symbolic check (e.g. P2: ``C + C^T == 0`` identically) runs on
the very expression the toolkit uses, not on a second transcription. Float
constants become exact rationals (their binary value).
"""

import casadi as ca
import sympy as sp

__all__ = ["to_sympy"]

_UNARY = {
    ca.OP_NEG: lambda a: -a, ca.OP_SQ: lambda a: a * a, ca.OP_TWICE: lambda a: 2 * a,
    ca.OP_INV: lambda a: 1 / a, ca.OP_SIN: sp.sin, ca.OP_COS: sp.cos, ca.OP_TAN: sp.tan,
    ca.OP_EXP: sp.exp, ca.OP_LOG: sp.log, ca.OP_SQRT: sp.sqrt, ca.OP_FABS: sp.Abs,
    ca.OP_SIGN: sp.sign, ca.OP_TANH: sp.tanh, ca.OP_ATAN: sp.atan, ca.OP_ASIN: sp.asin,
    ca.OP_ACOS: sp.acos, ca.OP_SINH: sp.sinh, ca.OP_COSH: sp.cosh, ca.OP_ASSIGN: lambda a: a,
}
_BINARY = {
    ca.OP_ADD: lambda a, b: a + b, ca.OP_SUB: lambda a, b: a - b,
    ca.OP_MUL: lambda a, b: a * b, ca.OP_DIV: lambda a, b: a / b,
    ca.OP_POW: lambda a, b: a ** b, ca.OP_CONSTPOW: lambda a, b: a ** b,
    ca.OP_ATAN2: sp.atan2,
}


def to_sympy(f, names=None):
    """Translate an SX Function into SymPy matrices.

    Parameters
    ----------
    f : casadi.Function
        An SX Function (dense inputs; outputs may be sparse).
    names : list of str, optional
        Base names of the input symbols (default: ``f.name_in()``).

    Returns
    -------
    inputs : list of sympy.Matrix
        One column of symbols per input.
    outputs : list of sympy.Matrix
        The outputs, shaped as ``f``'s.

    Raises
    ------
    NotImplementedError
        For an operation outside the elementary ones above.
    """
    names = names or f.name_in()
    inputs = [sp.Matrix(f.numel_in(k), 1, lambda i, _, k=k: sp.Symbol(f"{names[k]}_{i}", real=True))
              for k in range(f.n_in())]
    outputs = [sp.zeros(f.size1_out(k), f.size2_out(k)) for k in range(f.n_out())]
    where = [list(zip(f.sparsity_out(k).row(), f.sparsity_out(k).get_col())) for k in range(f.n_out())]
    work = {}
    for k in range(f.n_instructions()):
        op, ins, outs = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            work[outs[0]] = inputs[ins[0]][ins[1]]
        elif op == ca.OP_OUTPUT:
            r, c = where[outs[0]][outs[1]]  # nonzero index -> (row, col) of the sparsity
            outputs[outs[0]][r, c] = work[ins[0]]
        elif op == ca.OP_CONST:
            work[outs[0]] = sp.Rational(f.instruction_constant(k))
        elif op in _UNARY:
            work[outs[0]] = _UNARY[op](work[ins[0]])
        elif op in _BINARY:
            work[outs[0]] = _BINARY[op](work[ins[0]], work[ins[1]])
        else:
            raise NotImplementedError(f"CasADi operation {op} has no SymPy translation here")
    return inputs, outputs
