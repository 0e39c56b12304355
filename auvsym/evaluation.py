"""Evaluating CasADi Functions on NumPy arrays without conversions.

A Function called from Python converts every argument to a ``casadi.DM`` and
every result back: at 10^4 samples of 21 outputs that costs as much as the
compiled arithmetic. `Buffered` calls it through ``Function.buffer()``
instead, CasADi reading and writing NumPy memory directly (measured on the
fleet Lyapunov functions of `paper`: 2.2e5 instead of 1.0e5 samples/s).
"""

import casadi as ca
import numpy as np

__all__ = ["Buffered"]


class Buffered:
    """A Function with its arguments and results in NumPy memory.

    Parameters
    ----------
    f : casadi.Function
        Any Function; sparse inputs or outputs are densified first.

    Notes
    -----
    Each argument is held as an array of shape (cols, rows) in C order, the
    column-major layout CasADi reads; `__call__` returns views (rows, cols)
    of the result buffers, overwritten by the next call.
    """

    def __init__(self, f):
        if not all(f.sparsity_in(i).is_dense() for i in range(f.n_in())) or \
                not all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):
            args = [ca.MX.sym(f.name_in(i), f.size_in(i)) for i in range(f.n_in())]
            f = ca.Function(f.name(), args, [ca.densify(r) for r in f.call(args)], f.name_in(), f.name_out())
        self.function = f
        self.buffer, self.trigger = f.buffer()
        self.args = [np.zeros((f.size2_in(i), f.size1_in(i))) for i in range(f.n_in())]
        self.results = [np.zeros((f.size2_out(i), f.size1_out(i))) for i in range(f.n_out())]
        for i, a in enumerate(self.args):
            self.buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self.results):
            self.buffer.set_res(i, memoryview(r))

    def __call__(self, *args):
        """Evaluate on arrays of the inputs' shapes (rows, cols) (a vector for one column)."""
        for buf, a in zip(self.args, args):
            a = np.asarray(a, dtype=float)
            buf[:] = a.T if a.ndim == 2 else a.reshape(buf.shape)
        self.trigger()
        return [r.T for r in self.results]
