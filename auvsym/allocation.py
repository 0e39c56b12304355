"""Control allocation: actuator commands for a commanded generalized force (SPEC section 13).

Given the effectiveness ``B`` (6 x m, `auvsym.actuators.effectiveness`), the
quantized command ``tau_q`` (6,) and each actuator's range
``[u_min, u_max]``, the allocation is

    u = argmin |W (B u - tau_q)|^2 + eps |u|^2   subject to   u_min <= u <= u_max,

``W`` a diagonal 6 x 6 weight (default: the identity, `DEFAULT_WEIGHTS`) and
``eps > 0`` (default `DEFAULT_EPS`) the regularization that makes the
problem strictly convex, so its minimizer is unique even when ``B`` has
fewer than m independent columns (8 thrusters, 6 DOF).

Method
------
The box-constrained QP ``min 1/2 u' H u + g' u``, ``H = (W B)' (W B) + eps
I``, ``g = -(W B)' W tau_q``, written as CasADi SX expressions, in three
stages, each run only when the one before did not end at the minimizer
(``Function.conditional``: branches in the generated C, no loop):

1. the unconstrained minimizer ``-H^-1 g`` (an LDL' factorization of the
   positive definite ``H``: no pivoting, no square root). Strictly inside
   the box it is the answer (the problem is strictly convex and no limit is
   active), and an unsaturated call costs this one solve;
2. up to `default_iterations` steps of the primal-dual active set method
   (Hintermueller, Ito and Kunisch, *SIAM J. Optim.* 13(3), 2002,
   `_pdas_step`): the minimizer with the commands of the current sets held
   at their bounds (``H_FF u_F = -(g_F + H_FA u_A)``, LDL' of the masked
   ``H``), then the sets from its multipliers. When the sets repeat, the
   point satisfies the KKT conditions: it is the exact minimizer (up to
   rounding), whatever the number of commands that saturate, usually in two
   or three steps. For a constant ``B`` (thrusters) the step works on the
   constant ``H^-1`` instead (`_pdas_step_inverse`): the fixed commands'
   multipliers come out of its solve, without a product by ``H``. The
   method is not guaranteed to settle for every ``H``, so
3. should it not, up to as many steps of an exact primal active-set method
   (Nocedal and Wright, *Numerical Optimization*, 2nd ed., Algorithm 16.3),
   which cannot cycle, from the primal-dual point clipped to the box. Each
   step finds the minimizer over the free commands, steps towards it as far
   as the box allows (fixing the first commands it meets), and, after a
   full step, frees the first fixed command whose multiplier has the wrong
   sign (beyond the rounding scale of its gradient, `MULTIPLIER_RTOL`).

No stage has a tolerance on the objective or on a step.

Why not CasADi's ``qrqp``: it code-generates without heap too (CASADI-NOTES),
but on an 8 x 8 problem of this form (``B`` of standard normal entries,
``eps = 1e-6``, limits ``[-5, 8]``) it reported
"Converged" at a point 3.6 outside the box (primal infeasibility 3.6, 6.7
from the true minimizer); the method here is tested against
``scipy.optimize.lsq_linear`` instead (tests/test_allocation.py). Each of its
parts is SX: its generated C is straight-line arithmetic with ``fmin``,
``fmax``, ``fabs`` and one ``sqrt`` (the residual's norm), and the branches
between the stages and steps: no heap, no loop, a bounded cost per call.

When the iteration bound of the last stage is reached before the optimum
(its last step still fixed or freed a command), the output ``converged`` is 0: the command
``u`` returned is then feasible (inside the box) and no worse than the
start, but not the minimizer. Callers must read the flag; it is never a
silent wrong answer.
"""

import casadi as ca
import numpy as np

from .errors import AuvsymError

__all__ = ["DEFAULT_EPS", "DEFAULT_WEIGHTS", "MULTIPLIER_RTOL", "default_iterations",
           "allocation_function", "free_minimizer", "AllocationError"]

#: The regularization ``eps`` of the allocation (``eps |u|^2``), in the
#: units of ``|W tau|^2 / |u|^2``. It trades two errors. For an attainable
#: ``tau_q`` it leaves the bias ``B u - tau_q = -eps (W B B' W + eps I)^-1 ...``,
#: of size about ``eps |tau_q| / sigma_min(W B)^2`` (3e-4 N at 100 N for an
#: 8-thruster ROV, sigma_min^2 = 0.057). Outside the attainable set the
#: objective is flat along the null space of ``W B`` up to ``eps``: the
#: gradient's rounding noise (about 1e-16 |W B|^2 |u|) then moves the
#: minimizer by noise / eps, so a smaller ``eps`` makes the minimizer itself
#: ill-determined in double precision (by any solver: at 1e-9 ours and
#: ``lsq_linear`` differ by 1e-2 N). 1e-6 keeps that below 1e-9 of the range.
DEFAULT_EPS = 1e-6
#: The diagonal of ``W`` (surge, sway, heave, roll, pitch, yaw).
DEFAULT_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
#: A fixed command is freed when its multiplier has the wrong sign by more
#: than this times a bound on the rounding scale of its gradient,
#: ``|g_k| + (sum_j |H_kj|) max_j |u_j|``, so rounding noise around a zero multiplier
#: never frees and re-fixes a command forever.
MULTIPLIER_RTOL = 1e-12


class AllocationError(AuvsymError):
    """A bad argument to `allocation_function`."""


def default_iterations(m):
    """The iteration bound of each stage for `m` actuators: ``m + 2``.

    The primal-dual steps usually settle in two or three. The primal
    active-set method, the fallback, changes one command's status per iteration
    (or several at once, when they reach their bounds together); starting
    from the clipped unconstrained minimizer it needs about one iteration
    per saturated actuator plus one, and rarely frees one it fixed. The
    bound leaves room for each command to be fixed, freed and fixed again.
    """
    return m + 2


def _ldl_solve(M, r):
    """``M^-1 r`` for a symmetric positive definite SX matrix `M` (m x m) by
    LDL' without pivoting (no square root); only its lower triangle is read."""
    m = M.size1()
    L = [[None] * m for _ in range(m)]
    d = [None] * m
    for j in range(m):
        Ld = [L[j][k] * d[k] for k in range(j)]
        d[j] = M[j, j] - sum((Ld[k] * L[j][k] for k in range(j)), ca.SX(0))
        for i in range(j + 1, m):
            L[i][j] = (M[i, j] - sum((L[i][k] * Ld[k] for k in range(j)), ca.SX(0))) / d[j]
    y = [None] * m
    for i in range(m):
        y[i] = r[i] - sum((L[i][k] * y[k] for k in range(i)), ca.SX(0))
    x = [None] * m
    for i in reversed(range(m)):
        x[i] = y[i] / d[i] - sum((L[k][i] * x[k] for k in range(i + 1, m)), ca.SX(0))
    return ca.vertcat(*x)


def _face_step(H, grad, free):
    """The step ``p`` to the minimizer of ``1/2 u' H u + g' u`` over the
    commands with ``free = 1`` (the others held: ``p = 0`` there), from a
    point of gradient `grad`: ``H_FF p_F = -grad_F``."""
    return _ldl_solve(_masked(H, free), -free * grad)


def _masked(H, keep):
    """The lower triangle of `H` on the rows and columns where the 0/1 vector
    `keep` is 1, the identity elsewhere (a masked system, solved by `_ldl_solve`)."""
    m = H.size1()
    M = ca.SX(m, m)
    for i in range(m):
        M[i, i] = keep[i] * H[i, i] + (1 - keep[i])
        for j in range(i):
            M[i, j] = keep[i] * keep[j] * H[i, j]
    return M


def _first(mask):
    """A 0/1 vector with a 1 at the first 1 of the 0/1 vector `mask` (or none)."""
    taken, out = ca.SX(0), []
    for k in range(mask.numel()):
        out.append(mask[k] * (1 - taken))
        taken = taken + out[-1]
    return ca.vertcat(*out)


def _step(problem, u, grad, at_lo, at_hi):
    """One iteration of the active-set method: ``(u, grad, at_lo, at_hi, done)``.

    `problem` is ``(H, row sums of |H|, g, u_min, u_max)``; `grad` is ``H u + g``."""
    H, row_abs, g, lo, hi = problem
    free = 1 - at_lo - at_hi
    p = _face_step(H, grad, free)
    moving = free * (p != 0)
    safe_p = ca.if_else(p != 0, p, 1)
    ratio = ca.if_else(moving, ca.if_else(p < 0, (lo - u) / safe_p, (hi - u) / safe_p), ca.inf)
    alpha = ca.fmin(1, ca.mmin(ratio))
    blocked = (alpha < 1) * (ratio == alpha) * moving
    to_lo, to_hi = blocked * (p < 0), blocked * (p > 0)
    u = ca.if_else(to_lo, lo, ca.if_else(to_hi, hi, u + alpha * p))
    u = ca.fmin(ca.fmax(u, lo), hi)
    at_lo, at_hi = at_lo + to_lo, at_hi + to_hi
    full = alpha >= 1
    grad = H @ u + g
    scale = ca.fabs(g) + row_abs * ca.mmax(ca.fabs(u))
    wrong = at_lo * (-grad) + at_hi * grad  # > 0: the bound pushes the wrong way
    candidate = full * ((at_lo + at_hi) * (wrong > MULTIPLIER_RTOL * scale))
    vmax = ca.mmax(ca.if_else(candidate, wrong, -ca.inf))
    release = _first(candidate * (wrong == vmax))
    at_lo, at_hi = at_lo * (1 - release), at_hi * (1 - release)
    done = full * (ca.sum1(release) == 0)
    return u, grad, at_lo, at_hi, done


def _chain(name, params, state, step, n_iter):
    """``f(params..., state..., done) -> (state..., done)``: up to `n_iter`
    calls of ``step(params..., state...) -> (state..., done)``, each run only
    while the one before has not set ``done`` (nested ``Function.conditional``:
    the C stops there). `params` and `state` are ``(name, sparsity)`` pairs."""
    spec = [*params, *state, ("done", ca.Sparsity.dense(1, 1))]
    sym = lambda: [ca.MX.sym(v, sp) for v, sp in spec]  # noqa: E731
    S = sym()
    then = ca.Function(f"{name}_stop", S, S[len(params):])  # done: nothing more
    for k in reversed(range(n_iter)):
        S = sym()
        go_on = ca.Function(f"{name}_{k + 1}", S, then(*S[:len(params)], *step(*S[:-1])))
        then = ca.Function.conditional(f"{name}_until_{k + 1}", [go_on], then)
        S = sym()
        then = ca.Function(f"{name}_from_{k + 1}", S, then(S[-1], *S))
    return then


def _pdas_sets(c, mu, u, lo, hi, at_lo, at_hi):
    """The primal-dual active set update from the point `u` and its
    multipliers `mu` (``c = diag(H)``): ``(u clipped, at_lo, at_hi, done)``,
    done when the sets are unchanged (then ``u`` satisfies the KKT
    conditions: it is the minimizer)."""
    new_lo = (mu + c * (lo - u)) > 0
    new_hi = ((mu + c * (hi - u)) < 0) * (1 - new_lo)
    done = ca.logic_and(ca.sum1(ca.fabs(new_lo - at_lo)) == 0, ca.sum1(ca.fabs(new_hi - at_hi)) == 0)
    return ca.fmin(ca.fmax(u, lo), hi), new_lo, new_hi, done


def _pdas_step(H, g, lo, hi, at_lo, at_hi):
    """One step of the primal-dual active set method (Hintermueller, Ito and
    Kunisch, SIAM J. Optim. 13(3), 2002) for the box QP: the minimizer with
    the commands of the sets held at their bounds, then the sets from its
    multipliers ``mu = H u + g`` (`_pdas_sets`)."""
    free = 1 - at_lo - at_hi
    fixed = at_lo * lo + at_hi * hi
    p = _face_step(H, H @ fixed + g, free)
    u = fixed + free * p
    return _pdas_sets(ca.diag(H), H @ u + g, u, lo, hi, at_lo, at_hi)


def _pdas_step_inverse(G, c, u_free, lo, hi, at_lo, at_hi):
    """The step of `_pdas_step` for a constant ``H``, from its constant
    inverse ``G = H^-1`` and ``u_free = -G g``: with the fixed set ``A``
    held at ``b_A``, ``u = u_free - G_:A lam``, ``G_AA lam = (u_free -
    b)_A`` (LDL' of the masked ``G``), and the multipliers are ``mu = -lam``
    on ``A``, 0 on the free commands, without a product by ``H``."""
    fixed = at_lo + at_hi
    b = at_lo * lo + at_hi * hi
    lam = _ldl_solve(_masked(G, fixed), fixed * (u_free - b))  # exactly 0 on the free commands
    u = ca.if_else(fixed, b, u_free - G @ lam)
    return _pdas_sets(c, -lam, u, lo, hi, at_lo, at_hi)


def _active_set(inputs, B, tau, lo, hi, free, H, g, n_iter, name, io):
    """The iterations from ``u_free`` as a Function of ``(*inputs, u_free)``
    (`inputs`: the allocation's SX inputs, ``B`` among them unless it is a
    constant): up to `n_iter` primal-dual active set steps (`_pdas_step`, a
    few where many commands saturate at once), and, should they not settle,
    up to `n_iter` steps of the primal active-set method (`_step`), which
    cannot cycle, from their point clipped to the box; each step run only
    while the one before did not reach the optimum (`_chain`). A constant
    ``B`` makes ``H`` a constant of each step, so that its structural zeros
    (thrusters that share no degree of freedom) fold out of the masked
    factorization."""
    m = free.numel()
    constant = not ca.depends_on(H, ca.vertcat(*[ca.vec(x) for x in inputs]))
    dense = lambda v, r=m, c=1: (v, ca.Sparsity.dense(r, c))  # noqa: E731
    gs = ca.SX.sym("g", m)
    u, grad, at_lo, at_hi = (ca.SX.sym(v, m) for v in ("u", "grad", "at_lo", "at_hi"))
    if constant:  # H and its row sums are constants of the steps, not parameters
        Hs, ra, h_sym, ra_sym, h_spec, ra_spec = H, ca.sum2(ca.fabs(H)), [], [], [], []
    else:
        Hs, ra = ca.SX.sym("H", m, m), ca.SX.sym("row_abs", m)
        h_sym, ra_sym, h_spec, ra_spec = [Hs], [ra], [dense("H", m, m)], [dense("row_abs")]
    # the primal-dual steps: params (H, g, lo, hi), or (u_free, lo, hi) for a constant H; state (u, at_lo, at_hi)
    if constant:
        Hd = np.array(ca.evalf(H))
        first = ca.SX.sym("u_free", m)
        pd_step = ca.Function(f"{name}_pdas_step", [first, lo, hi, u, at_lo, at_hi],
                              list(_pdas_step_inverse(ca.SX(ca.DM(np.linalg.inv(Hd))), ca.SX(ca.DM(np.diag(Hd))),
                                                      first, lo, hi, at_lo, at_hi)))
        first_spec = dense("u_free")
    else:
        pd_step = ca.Function(f"{name}_pdas_step", [Hs, gs, lo, hi, u, at_lo, at_hi],
                              list(_pdas_step(Hs, gs, lo, hi, at_lo, at_hi)))
        first_spec = dense("g")
    pdas = _chain(f"{name}_pdas", [*h_spec, first_spec, dense("u_min"), dense("u_max")],
                  [dense("u"), dense("at_lo"), dense("at_hi")], pd_step, n_iter)
    # the primal steps: params (H, row_abs, g, lo, hi), state (u, grad, at_lo, at_hi)
    pr_step = ca.Function(f"{name}_iteration", [*h_sym, *ra_sym, gs, lo, hi, u, grad, at_lo, at_hi],
                          list(_step((Hs, ra, gs, lo, hi), u, grad, at_lo, at_hi)))
    primal = _chain(f"{name}_primal", [*h_spec, *ra_spec, dense("g"), dense("u_min"), dense("u_max")],
                    [dense("u"), dense("grad"), dense("at_lo"), dense("at_hi")], pr_step, n_iter)
    at_lo0 = free <= lo
    at_hi0 = (free >= hi) * (1 - at_lo0)
    mats = [] if constant else [H, ca.sum2(ca.fabs(H))]
    start = ca.Function(f"{name}_start", [*inputs, free], [*mats, g, at_lo0, at_hi0])
    uf = ca.SX.sym("u", m)
    finish = ca.Function(f"{name}_finish", [*inputs, uf], [ca.logic_or(uf <= lo, uf >= hi),
                                                          ca.norm_2(B @ uf - tau)])
    X = [ca.MX.sym(v, x.sparsity()) for v, x in zip(io["name_in"], (*inputs, free))]
    xlo, xhi = X[len(inputs) - 2], X[len(inputs) - 1]
    S = start(*X)
    Hm, ram = (S[0], S[1]) if not constant else (None, None)
    gm, alm, ahm = S[-3:]
    hm = [] if constant else [Hm]
    u1, lo1, hi1, done1 = pdas(*hm, X[-1] if constant else gm, xlo, xhi, ca.fmin(ca.fmax(X[-1], xlo), xhi), alm,
                               ahm, 0)
    # not settled: the primal method from the primal-dual point, its sets those of the box it touches
    P = [ca.MX.sym(v, sp) for v, sp in (*h_spec, *ra_spec, dense("g"), dense("u_min"), dense("u_max"), dense("u"))]
    Pg, Plo, Phi, Pu = P[-4:]
    a0 = Pu <= Plo
    h0 = (Pu >= Phi) * (1 - a0)
    Hu = (ca.DM(ca.evalf(H)) if constant else P[0]) @ Pu
    out = primal(*P[:-1], Pu, Hu + Pg, a0, h0, 0)
    fallback = ca.Function(f"{name}_fallback", P, [out[0], out[4]])
    keep = ca.Function(f"{name}_settled", P, [Pu, ca.MX(1)])
    mx_mats = [] if constant else [Hm, ram]
    u_end, done_end = ca.Function.conditional(f"{name}_settle", [fallback], keep)(done1, *mx_mats, gm, xlo, xhi, u1)
    saturated, residual = finish(*X[:-1], u_end)
    return ca.Function(f"{name}_active_set", X, [u_end, residual, saturated, done_end], io["name_in"], io["name_out"])


def _problem(B, tau_q, w, eps):
    """``(H, g)`` of the allocation's QP: ``H = (W B)' (W B) + eps I``, ``g = -(W B)' W tau_q``."""
    WB = ca.diag(ca.DM(w)) @ B
    return WB.T @ WB + eps * ca.SX.eye(B.size2()), -WB.T @ (ca.DM(w) * tau_q)


def free_minimizer(B, tau_q, weights=None, eps=DEFAULT_EPS):
    """The allocation's minimizer without limits, ``-H^-1 g`` (module
    docstring), as the allocation computes it (the same LDL'), for SX `B`
    (6 x m) and `tau_q` (6): the allocation returns it whenever it lies
    strictly inside the limits."""
    H, g = _problem(B, tau_q, _weights(weights), eps)
    return _ldl_solve(H, -g)


def _weights(weights):
    w = np.asarray(DEFAULT_WEIGHTS if weights is None else weights, dtype=float).reshape(-1)
    if w.shape != (6,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise AllocationError(f"weights must be 6 positive finite numbers (the diagonal of W), got {weights!r}")
    return w


def allocation_function(m, weights=None, eps=DEFAULT_EPS, iterations=None, name="allocate", B=None):
    """The allocation as a CasADi Function (module docstring).

    Parameters
    ----------
    m : int
        Number of actuators (>= 1).
    weights : sequence of 6 float, optional
        Diagonal of ``W``; default `DEFAULT_WEIGHTS`.
    eps : float
        The regularization, > 0; default `DEFAULT_EPS`.
    iterations : int, optional
        Iteration bound of the active-set method; default
        ``default_iterations(m)``.
    name : str
        The Function's name (its C symbol).
    B : array_like (6 x m), optional
        A constant effectiveness (thrusters: ``B`` does not depend on
        ``nu``). The Function then has no input ``B``, and ``H``, the
        minimizer without limits (a constant matrix times ``tau_q``) and
        the structural zeros of ``H`` fold into its code.

    Returns
    -------
    casadi.Function
        ``allocate(B (6 x m), tau_q (6), u_min (m), u_max (m)) -> (u (m),
        residual (1): |B u - tau_q|, saturated (m): 1 where u is at a limit,
        converged (1): 1 if the optimum was reached within the bound)``,
        without the input ``B`` when `B` is given. Requires ``u_min <
        u_max`` elementwise (not checked by the Function).
    """
    if not isinstance(m, (int, np.integer)) or isinstance(m, bool) or m < 1:
        raise AllocationError(f"m (the number of actuators) must be a positive integer, got {m!r}")
    w = _weights(weights)
    if not (isinstance(eps, (int, float)) and np.isfinite(eps) and eps > 0):
        raise AllocationError(f"eps must be a positive finite number, got {eps!r}")
    n_iter = default_iterations(m) if iterations is None else iterations
    if not isinstance(n_iter, (int, np.integer)) or isinstance(n_iter, bool) or n_iter < 1:
        raise AllocationError(f"iterations must be a positive integer, got {iterations!r}")
    tau, lo, hi = ca.SX.sym("tau_q", 6), ca.SX.sym("u_min", m), ca.SX.sym("u_max", m)
    if B is None:
        Bx = ca.SX.sym("B", 6, m)
        inputs, names = [Bx, tau, lo, hi], ["B", "tau_q", "u_min", "u_max"]
    else:
        Bd = np.asarray(B, dtype=float)
        if Bd.shape != (6, m) or not np.all(np.isfinite(Bd)):
            raise AllocationError(f"B must be a finite 6 x {m} matrix, got shape {Bd.shape}")
        Bx = ca.sparsify(ca.SX(ca.DM(Bd)))  # its zeros structural, so that they fold
        inputs, names = [tau, lo, hi], ["tau_q", "u_min", "u_max"]
    H, g = _problem(Bx, tau, w, eps)
    u_free = _ldl_solve(H, -g)
    io = dict(name_in=[*names, "u_free"], name_out=["u", "residual", "saturated", "converged"])
    free = ca.SX.sym("u_free", m)
    inside = ca.Function(f"{name}_inside", [*inputs, free],
                         [free, ca.norm_2(Bx @ free - tau), ca.SX.zeros(m), ca.SX(1)], io["name_in"],
                         io["name_out"])
    # the iterations start from u_free, an input here so that the switch below computes it once
    active = _active_set(inputs, Bx, tau, lo, hi, free, H, g, int(n_iter), name, io)
    # MX: the minimizer without limits, then one of the two, chosen at run time (a branch in the C)
    X = [ca.MX.sym(v, x.sparsity()) for v, x in zip(names, inputs)]
    um = ca.Function(f"{name}_free", inputs[:-2], [u_free], names[:-2], ["u_free"])(*X[:-2])
    lom, him = X[-2], X[-1]
    strictly_inside = ca.mmin(ca.fmin(um - lom, him - um)) > 0
    switch = ca.Function.conditional(f"{name}_switch", [active], inside)
    out = switch(strictly_inside, *X, um)
    return ca.Function(name, X, out, names, ["u", "residual", "saturated", "converged"])
