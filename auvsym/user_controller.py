"""Users' own controllers (SPEC section 6): a CasADi Function saved with
``Function.save``, with exactly the interface of the paper's law, used in
place of it by ``verify``, ``simulate`` and ``codegen``.

Such a file is trusted input: CasADi deserialises it (it may hold any
CasADi expression), so it is loaded only when the user names it. What
auvsym checks is the interface: the number, order, names and shapes of the
inputs and outputs, and that the Function has no free symbols. A mismatch
is an `auvsym.errors.AuvsymError` naming the file and the first input or
output that differs.
"""

import dataclasses
from pathlib import Path

import casadi as ca

from .control_law import INPUTS, OUTPUTS
from .errors import AuvsymError

__all__ = ["ControllerFileError", "UserController", "load_controller", "check_interface"]


class ControllerFileError(AuvsymError):
    """A controller file that cannot be read or has the wrong interface."""


@dataclasses.dataclass(frozen=True)
class UserController:
    """A user's controller, loaded and checked."""

    path: Path  #: the file it was loaded from
    sha256: str  #: of the file's bytes
    function: ca.Function  #: the saved Function (interface checked)

    @property
    def label(self):
        """``file NAME (sha256 0123456789ab)``: how reports name it."""
        return f"file {self.path.name} (sha256 {self.sha256[:12]})"

    def require_symbolic(self):
        """Raise `ControllerFileError` unless the Function can be called on SX
        symbols, which verification needs (its derivatives along the closed
        loop are taken symbolically); a Function built on an external or a
        rootfinder can be simulated and exported, not verified."""
        from .control_law import controller_symbols
        try:
            self.function.call(controller_symbols())
        except RuntimeError as exc:
            first = next((ln for ln in str(exc).splitlines() if ln.strip()), "")
            raise ControllerFileError(f"controller file {str(self.path)!r}: cannot be evaluated on CasADi SX "
                                      f"symbols, which verify needs ({first.strip()[:160]})") from None

    def to_json(self):
        return {"source": "file", "path": str(self.path), "sha256": self.sha256,
                "function": self.function.name(), "class": self.function.class_name()}


def load_controller(path):
    """Load and check a controller file.

    Parameters
    ----------
    path : str or pathlib.Path
        A file written by ``casadi.Function.save``.

    Returns
    -------
    UserController

    Raises
    ------
    ControllerFileError
        The file is missing, not a saved CasADi Function, or its interface
        differs from SPEC section 6 (the message names the input or output).
    """
    from .files import sha256_file
    path = Path(path)
    if not path.is_file():
        raise ControllerFileError(f"controller file {str(path)!r}: not found (or not a regular file)")
    try:
        f = ca.Function.load(str(path))
    except RuntimeError as exc:
        first = next((ln for ln in str(exc).splitlines() if ln.strip()), "unreadable")
        raise ControllerFileError(f"controller file {str(path)!r}: not a CasADi Function saved with "
                                  f"Function.save ({first.strip()[:200]})") from None
    check_interface(f, str(path))
    return UserController(path, sha256_file(path), f)


def check_interface(f, source="controller"):
    """Raise `ControllerFileError` unless `f` has the interface of SPEC
    section 6: inputs ``eta(6), nu(6), consensus(3), consensus_rate(3),
    ref(9), att_ref(9), offset(3), gains(6)`` and outputs ``tau(6), e_v(6),
    alpha(6)``, in this order, dense column vectors, and no free symbols."""
    for kind, table, count, name_of, sparsity_of in (
            ("input", INPUTS, f.n_in(), f.name_in, f.sparsity_in),
            ("output", OUTPUTS, f.n_out(), f.name_out, f.sparsity_out)):
        expected = ", ".join(f"{n}({s})" for n, s, *_ in table)
        if count != len(table):
            raise ControllerFileError(f"controller file {source!r}: {count} {kind}s, SPEC section 6 has "
                                      f"{len(table)}: {expected}")
        for k, (name, size, *_) in enumerate(table):
            got, sp = name_of(k), sparsity_of(k)
            if got != name:
                raise ControllerFileError(f"controller file {source!r}: {kind} {k} is named {got!r}, "
                                          f"expected {name!r} ({kind}s: {expected})")
            if sp.size() != (size, 1) or not sp.is_dense():
                shape = f"{sp.size1()}x{sp.size2()}" + ("" if sp.is_dense() else " sparse")
                raise ControllerFileError(f"controller file {source!r}: {kind} {name!r} is {shape}, "
                                          f"expected a dense {size}x1 column")
    if f.has_free():
        raise ControllerFileError(f"controller file {source!r}: the Function has free symbols "
                                  f"{', '.join(f.get_free()[:5])}: every value must be an input")
