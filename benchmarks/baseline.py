"""A plain NumPy implementation of the same model and control law, for the
benchmarks to compare against (written independently of auvsym's symbolic
core: alpha_dot is derived by hand with the chain rule, not by CasADi).

It covers what the paper scenario needs: the vehicle of SPEC section 2, the
kinematics, the control law of SPEC section 6 with the same bracketed Newton
solve of eq. (49), both quantizers, and the sampled-data loop with one RK4
step per control period (the same scheme as auvsym's default ``rk``).
tests/test_baseline.py checks it against auvsym.
"""

import numpy as np

__all__ = ["BaselineVehicle", "BaselineFleet", "controller", "rotation", "euler_T", "euler_T_inv"]


def cross(a, b):
    """a x b for 3-vectors (np.cross is slow on small arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rotation(eta2):
    phi, theta, psi = eta2
    cph, sph, cth, sth, cps, sps = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    return np.array([[cps * cth, -sps * cph + cps * sth * sph, sps * sph + cps * cph * sth],
                     [sps * cth, cps * cph + sph * sth * sps, -cps * sph + sth * sps * cph],
                     [-sth, cth * sph, cth * cph]])


def euler_T(eta2):
    phi, theta = eta2[0], eta2[1]
    return np.array([[1.0, 0.0, -np.sin(theta)],
                     [0.0, np.cos(phi), np.cos(theta) * np.sin(phi)],
                     [0.0, -np.sin(phi), np.cos(theta) * np.cos(phi)]])


def euler_T_dot(eta2, eta2_dot):
    """d/dt T(eta2) = dT/dphi phi_dot + dT/dtheta theta_dot."""
    phi, theta = eta2[0], eta2[1]
    sph, cph, sth, cth = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    dphi = np.array([[0, 0, 0], [0, -sph, cth * cph], [0, -cph, -cth * sph]])
    dtheta = np.array([[0, 0, -cth], [0, 0, -sth * sph], [0, 0, -sth * cph]])
    return dphi * eta2_dot[0] + dtheta * eta2_dot[1]


def euler_T_inv(eta2):
    phi, theta = eta2[0], eta2[1]
    sph, cph, cth, tth = np.sin(phi), np.cos(phi), np.cos(theta), np.tan(theta)
    return np.array([[1.0, sph * tth, cph * tth], [0.0, cph, -sph], [0.0, sph / cth, cph / cth]])


class BaselineVehicle:
    """M, C(nu), D(nu), g(eta) of SPEC section 2 from an auvsym Vehicle's numbers."""

    def __init__(self, v):
        self.M = np.array(v.M)
        self.Minv = np.linalg.inv(self.M)
        self.DL = np.diag(v.linear_damping)
        self.dQ = np.array(v.quadratic_damping)
        self.W, self.B = v.weight, v.buoyancy
        self.rg, self.rb = np.array(v.r_g), np.array(v.r_b)

    def C(self, nu):
        M = self.M
        p1 = M[:3, :3] @ nu[:3] + M[:3, 3:] @ nu[3:]
        p2 = M[3:, :3] @ nu[:3] + M[3:, 3:] @ nu[3:]
        C = np.zeros((6, 6))
        C[:3, 3:] = C[3:, :3] = -skew(p1)
        C[3:, 3:] = -skew(p2)
        return C

    def D(self, nu):
        return self.DL + np.diag(self.dQ * np.abs(nu))

    def g(self, eta):
        Rt = rotation(eta[3:]).T
        fg, fb = Rt @ np.array([0, 0, self.W]), -Rt @ np.array([0, 0, self.B])
        return -np.concatenate([fg + fb, cross(self.rg, fg) + cross(self.rb, fb)])

    def nu_dot(self, eta, nu, force):
        return self.Minv @ (force - self.C(nu) @ nu - self.D(nu) @ nu - self.g(eta))


def solve_tau(A, e_v, eps, delta, max_iter=200):
    """Eq. (49) per channel, iterated to convergence: Newton's method on
    ``psi(y) = y (1 + s delta tanh y) = |b|`` inside the bracket
    ``[|b|/(1+delta), |b|/(1-delta)]``, bisecting when a step leaves it.

    A different algorithm from auvsym's fixed Halley steps, and plain: a
    Python loop until every channel's last step moved ``y`` by at most an ulp
    or so (4 to 6 iterations usually, up to about 90 where the root is nearly
    triple).
    """
    b = A * e_v / eps
    sd = np.where(b < 0, -delta, delta)
    bb = np.abs(b)
    lo, hi = bb / (1 + delta), bb / (1 - delta)
    y = bb / (1 + sd * np.tanh(bb))
    for _ in range(max_iter):
        th = np.tanh(y)
        f = y * (1 + sd * th) - bb
        lo = np.where(f < 0, y, lo)
        hi = np.where(f > 0, y, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            yn = y - f / (1 + sd * (th + y * (1 - th * th)))
        yn = np.where(f == 0, y, np.where((yn > lo) & (yn < hi), yn, 0.5 * (lo + hi)))
        done = np.abs(yn - y) <= 4.5e-16 * y
        y = yn
        if np.all(done):
            break
    else:
        raise RuntimeError(f"eq. (49) did not converge in {max_iter} iterations")
    return A * np.where(bb > 0, y / np.where(bb > 0, bb, 1.0), 1.0)


def controller(veh, eta, nu, c, c_rate, ref, att, d, gains, with_alpha_dot=False):
    """The control law of SPEC section 6; returns (tau, e_v, alpha) (and alpha_dot)."""
    k1, k2, kev, eps, delta, tau_min = gains
    eta1, eta2, nu1, nu2 = eta[:3], eta[3:], nu[:3], nu[3:]
    R, T, Ti = rotation(eta2), euler_T(eta2), euler_T_inv(eta2)
    e1, e2 = eta1 - ref[:3] - d, eta2 - att[:3]
    w = -k1 * e1 - c + ref[3:6]
    v = -k2 * e2 + att[3:6]
    alpha = np.concatenate([R.T @ w, T @ v])
    e_v = nu - alpha
    # alpha_dot by hand: R_dot = R S(nu2), e1_dot = R nu1 - eta1d_dot, eta2_dot = T^-1 nu2
    e1_dot = R @ nu1 - ref[3:6]
    w_dot = -k1 * e1_dot - c_rate + ref[6:9]
    eta2_dot = Ti @ nu2
    v_dot = -k2 * (eta2_dot - att[3:6]) + att[6:9]
    alpha_dot = np.concatenate([-skew(nu2) @ (R.T @ w) + R.T @ w_dot, euler_T_dot(eta2, eta2_dot) @ v + T @ v_dot])
    Xi = np.concatenate([R.T @ c, Ti.T @ e2])
    A = (veh.M @ alpha_dot + veh.C(nu) @ nu + veh.D(nu) @ nu + veh.g(eta) - Xi - kev * e_v
         - tau_min * np.tanh(e_v / eps))
    tau = solve_tau(A, e_v, eps, delta)
    return (tau, e_v, alpha, alpha_dot) if with_alpha_dot else (tau, e_v, alpha)


def log_quantize(u, sigma, u0):
    """Eq. (7), elementwise, by the closed form."""
    a = np.abs(u)
    ln_r = np.log((1 + sigma) / (1 - sigma))
    n = np.maximum(0, np.ceil(np.log(np.maximum(a, 1e-300) * (1 - sigma) / u0) / ln_r))
    v = u0 * np.exp(n * ln_r)
    v = np.where(a > v / (1 - sigma), v * (1 + sigma) / (1 - sigma),
                 np.where((n > 0) & (a <= v / (1 + sigma)), v * (1 - sigma) / (1 + sigma), v))
    return np.where(a < u0 / (1 + sigma), 0.0, np.sign(u) * v)


def _level(k, delta, u_min, ln_r):
    """Value of level k (0; u_1 < u_1 (1+delta) < u_2 < ...), u_i = u_min rho^(1-i)."""
    if k <= 0:
        return 0.0
    i1, half = divmod(k - 1, 2)
    return u_min * np.exp(i1 * ln_r) * (1 + half * delta)


def _levels(delta, u_min, a):
    """Lowest and highest hysteresis levels whose band contains a (closed form)."""
    ln_r = np.log((1 + delta) / (1 - delta))
    c2 = np.log(1 + delta) / ln_r
    x = np.log(max(a, 1e-300 * u_min) / u_min) / ln_r

    def fix(k):
        v = _level(k, delta, u_min, ln_r)
        if k > 0 and a > v / (1 - delta):
            return k + 1
        if k > 1 and a <= v / (1 + delta):
            return k - 1
        return k
    j = max(np.ceil(x), 1)
    k_up = 0 if a < u_min else fix(int(2 * j - 1 if x <= j - 1 + (1 - c2) else 2 * j))
    k_dn = 0 if a <= u_min / (1 + delta) else fix(int(max(2 * np.ceil(x), 2 * np.ceil(x + c2) - 1, 0)))
    return _level(k_up, delta, u_min, ln_r), _level(k_dn, delta, u_min, ln_r)


def hysteresis(u, q_prev, delta, u_min):
    """The state machine of SPEC section 4 (zero band [0, u_min)), elementwise loop."""
    out = np.empty_like(u)
    for k, (x, q) in enumerate(zip(u, q_prev)):
        a = abs(x)
        w = abs(q) if q * x > 0 else 0.0
        up = a > w / (1 - delta) if w > 0 else a >= u_min
        down = w > 0 and a <= w / (1 + delta)
        if up or down:
            low, high = _levels(delta, u_min, a)
            w = low if up else high
        out[k] = np.sign(x) * w
    return out


class BaselineFleet:
    """The sampled-data loop of the paper scenario in NumPy (exact observers)."""

    def __init__(self, scenario, ref_fn):
        self.sc = scenario
        self.veh = [BaselineVehicle(a.model) for a in scenario.agents]
        self.nbrs = [scenario.graph.neighbors(i) for i in range(scenario.n)]
        self.d = [np.array(a.offset) for a in scenario.agents]
        self.gains = scenario.gains_vector()
        self.ref_fn = ref_fn  # t -> (ref (9,), att (9,))
        self.n = scenario.n

    def rhs(self, x, force):
        out = np.empty_like(x)
        for i in range(self.n):
            eta, nu = x[12 * i:12 * i + 6], x[12 * i + 6:12 * i + 12]
            out[12 * i:12 * i + 3] = rotation(eta[3:]) @ nu[:3]
            out[12 * i + 3:12 * i + 6] = euler_T_inv(eta[3:]) @ nu[3:]
            out[12 * i + 6:12 * i + 12] = self.veh[i].nu_dot(eta, nu, force[6 * i:6 * i + 6])
        return out

    def step(self, x, q, t, dt):
        """One control period: measure, control, quantize, RK4. Returns (x, q, tau)."""
        sc, n = self.sc, self.n
        ref, att = self.ref_fn(t)
        e1 = [x[12 * i:12 * i + 3] - ref[:3] - self.d[i] for i in range(n)]
        m = sc.measurement
        tau = np.empty(6 * n)
        for i in range(n):
            c, cr = np.zeros(3), np.zeros(3)
            for j, a in self.nbrs[i]:
                rel = e1[i] - e1[j]
                if m.kind == "logarithmic":
                    c += a * log_quantize(rel, m.sigma, m.u0)
                else:
                    c += a * rel
                    Ri, Rj = rotation(x[12 * i + 3:12 * i + 6]), rotation(x[12 * j + 3:12 * j + 6])
                    cr += a * (Ri @ x[12 * i + 6:12 * i + 9] - Rj @ x[12 * j + 6:12 * j + 9])
            tau[6 * i:6 * i + 6] = controller(self.veh[i], x[12 * i:12 * i + 6], x[12 * i + 6:12 * i + 12],
                                              c, cr, ref, att, self.d[i], self.gains)[0]
        inp = sc.input
        q = hysteresis(tau, q, inp.delta, inp.u_min) if inp.kind == "hysteresis" else tau
        k1 = self.rhs(x, q)
        k2 = self.rhs(x + 0.5 * dt * k1, q)
        k3 = self.rhs(x + 0.5 * dt * k2, q)
        k4 = self.rhs(x + dt * k3, q)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), q, tau

    def v3_dot(self, x, t, q):
        """V3 and its derivative along the closed loop with applied force q (6 n,),
        the consensus piecewise constant (log quantizer): the verification's
        eq. (54) left-hand side, by hand."""
        sc, n = self.sc, self.n
        ref, att = self.ref_fn(t)
        m = sc.measurement
        eta = [x[12 * i:12 * i + 6] for i in range(n)]
        nu = [x[12 * i + 6:12 * i + 12] for i in range(n)]
        e1 = [eta[i][:3] - ref[:3] - self.d[i] for i in range(n)]
        e2 = [eta[i][3:] - att[:3] for i in range(n)]
        V1 = V2 = V3kin = V1d = V2d = V3kind = 0.0
        for i in range(n):
            c, g = np.zeros(3), np.zeros(3)
            for j, a in self.nbrs[i]:
                c += a * log_quantize(e1[i] - e1[j], m.sigma, m.u0)
                g += a * (e1[i] - e1[j])
            tau, e_v, alpha, alpha_dot = controller(self.veh[i], eta[i], nu[i], c, np.zeros(3), ref, att,
                                                    self.d[i], self.gains, with_alpha_dot=True)
            R, Ti = rotation(eta[i][3:]), euler_T_inv(eta[i][3:])
            V1d += g @ (R @ nu[i][:3] - ref[3:6])
            V1 += 0.5 * g @ e1[i]          # sum_i g_i^T e1_i / 2 = |e_cc|^2 / 2
            V2 += 0.5 * e2[i] @ e2[i]
            V2d += e2[i] @ (Ti @ nu[i][3:] - att[3:6])
            M = self.veh[i].M
            V3kin += 0.5 * e_v @ M @ e_v
            V3kind += e_v @ M @ (self.veh[i].nu_dot(eta[i], nu[i], q[6 * i:6 * i + 6]) - alpha_dot)
        return V1 + V2 + V3kin, V1d + V2d + V3kind

    def run(self, x0, dt, steps):
        """Run `steps` periods from x0; returns the states (steps+1, 12 n)."""
        xs = np.empty((steps + 1, x0.size))
        xs[0], q = x0, np.zeros(6 * self.n)
        for k in range(steps):
            xs[k + 1], q, _ = self.step(xs[k], q, k * dt, dt)
        return xs


def paper_reference(t):
    """The helix of the built-in scenarios, eta1d and eta2d with derivatives, by hand."""
    w = 0.025
    s, c = np.sin(w * t), np.cos(w * t)
    ref = np.array([40 * s, 40 * (1 - c), 0.05 * t, 40 * w * c, 40 * w * s, 0.05,
                    -40 * w * w * s, 40 * w * w * c, 0.0])
    att = np.array([0.0, 0.0, w * t, 0.0, 0.0, w, 0.0, 0.0, 0.0])
    return ref, att
