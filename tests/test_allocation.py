"""Control allocation (SPEC section 13): the box-constrained, regularized
least-squares allocation against an independent bounded least-squares solve
(scipy's ``lsq_linear``), exact for attainable forces, within the limits
always, and its generated C: no heap, bit for bit the CasADi VM."""

import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from auvsym.actuators import Thruster, effectiveness
from auvsym.allocation import (DEFAULT_EPS, DEFAULT_WEIGHTS, AllocationError, allocation_function,
                               default_iterations)
from auvsym.toolchain import GENERATED_C_FLAGS, run_compiler
from auvsym.vehicle import load_vehicle

CRUISE = np.array([2.5, 0, 0, 0, 0, 0])  # m/s: REMUS 100's fins have authority at speed

# A BlueROV2-Heavy-like layout: 4 horizontal thrusters vectored at 45 deg
# near the corners, 4 vertical ones; T200-like asymmetric range (N).
_S = 1 / np.sqrt(2)
ROV_LAYOUT = [((0.156, 0.111, 0.085), (_S, -_S, 0)), ((0.156, -0.111, 0.085), (_S, _S, 0)),
              ((-0.156, 0.111, 0.085), (-_S, -_S, 0)), ((-0.156, -0.111, 0.085), (-_S, _S, 0)),
              ((0.12, 0.218, 0), (0, 0, -1)), ((0.12, -0.218, 0), (0, 0, -1)),
              ((-0.12, 0.218, 0), (0, 0, -1)), ((-0.12, -0.218, 0), (0, 0, -1))]
ROV_THRUST = (-40.0, 50.0)


def rov_geometry():
    thrusters = [Thruster(name=f"t{k + 1}", time_constant=0.1, position=p, direction=d, thrust=ROV_THRUST)
                 for k, (p, d) in enumerate(ROV_LAYOUT)]
    B = np.array(effectiveness(thrusters, np.zeros(6)), dtype=float)
    m = B.shape[1]
    return B, np.full(m, ROV_THRUST[0]), np.full(m, ROV_THRUST[1]), np.array([150, 150, 150, 30, 30, 30.0])


def remus_geometry():
    actuators = load_vehicle("remus100").actuators
    B = np.array(effectiveness(actuators, CRUISE), dtype=float)
    ranges = [[float(x) for x in a.command_range(CRUISE)] for a in actuators]
    lo, hi = np.array(ranges).T
    return B, lo, hi, np.array([60, 10, 10, 5, 10, 10.0])


GEOMETRIES = {"rov8": rov_geometry, "remus100": remus_geometry}


def constant_B(B, name="constant_B"):
    """The allocation specialized to the constant `B` (thrusters), behind the
    general signature (its input ``B`` unused) so that every test runs it."""
    f = allocation_function(B.shape[1], B=B)
    assert f.name_in() == ["tau_q", "u_min", "u_max"]
    Bs, tau = ca.MX.sym("B", *B.shape), ca.MX.sym("tau_q", 6)
    lo, hi = ca.MX.sym("u_min", B.shape[1]), ca.MX.sym("u_max", B.shape[1])
    return ca.Function(name, [Bs, tau, lo, hi], f(tau, lo, hi))


@pytest.fixture(scope="module", params=[*sorted(GEOMETRIES), "rov8, B folded in"])
def geometry(request):
    name = request.param.split(",")[0]
    B, lo, hi, scale = GEOMETRIES[name]()
    f = constant_B(B) if "folded" in request.param else allocation_function(B.shape[1])
    return name, B, lo, hi, scale, f


def reference(B, tau, lo, hi, eps=DEFAULT_EPS, weights=DEFAULT_WEIGHTS):
    """The oracle: ``lsq_linear`` of ``[W B; sqrt(eps) I] u ~ [W tau; 0]`` in the box."""
    m, w = B.shape[1], np.asarray(weights)
    A = np.vstack([w[:, None] * B, np.sqrt(eps) * np.eye(m)])
    b = np.concatenate([w * tau, np.zeros(m)])
    res = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15, max_iter=1000)
    assert res.success
    return res.x


def allocate_many(f, B, T, lo, hi):
    """`f` over the columns of `T` (6 x n): the outputs as arrays."""
    n = T.shape[1]
    out = f.map(n)(np.tile(B, (1, n)), T, np.tile(lo[:, None], (1, n)), np.tile(hi[:, None], (1, n)))
    return [np.array(o) for o in out]


def random_forces(rng, scale, n):
    """`n` forces (6 x n), each channel up to 1.5 times `scale`, most outside the attainable set."""
    return rng.normal(size=(6, n)) * scale[:, None] * rng.uniform(0, 1.5, n)


def assert_matches_reference(B, T, lo, hi, U, conv):
    assert np.all(conv == 1)
    assert np.all(U >= lo[:, None]) and np.all(U <= hi[:, None])
    ref = np.column_stack([reference(B, T[:, k], lo, hi) for k in range(T.shape[1])])
    tol = 1e-8 * np.maximum(1.0, hi - lo)[:, None]  # 1e-8 of each actuator's range
    err = np.abs(U - ref)
    assert np.all(err <= tol), f"max error {err.max():.3g} at force {np.argmax(err.max(axis=0))}"
    return err.max()


def test_outside_the_attainable_set_equals_bounded_least_squares(geometry):
    _, B, lo, hi, scale, f = geometry
    T = random_forces(np.random.default_rng(11), scale, 1000)
    U, _, _, conv = allocate_many(f, B, T, lo, hi)
    assert_matches_reference(B, T, lo, hi, U, conv)


@pytest.mark.slow
def test_bounded_least_squares_over_ten_thousand_forces(geometry):
    _, B, lo, hi, scale, f = geometry
    T = random_forces(np.random.default_rng(12), scale, 10_000)
    U, _, _, conv = allocate_many(f, B, T, lo, hi)
    assert_matches_reference(B, T, lo, hi, U, conv)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_asymmetric_limits_including_a_box_without_zero(geometry, seed):
    _, B, _, _, scale, f = geometry
    rng = np.random.default_rng(100 + seed)
    m = B.shape[1]
    lo = rng.uniform(-50, 5, m) * (1 if m == 8 else np.array([1, 0.005, 0.005]))
    hi = lo + rng.uniform(1, 60, m) * (1 if m == 8 else np.array([1, 0.005, 0.005]))
    T = random_forces(rng, scale, 300)
    U, _, sat, conv = allocate_many(f, B, T, lo, hi)
    assert_matches_reference(B, T, lo, hi, U, conv)
    assert np.array_equal(sat, ((U == lo[:, None]) | (U == hi[:, None])).astype(float))


@pytest.mark.parametrize("name", sorted(GEOMETRIES))
def test_inside_the_attainable_set_b_u_equals_tau(name):
    # B u = tau up to the bias eps |tau| / sigma_min^2 of the regularization;
    # at eps = 1e-13 that is below 1e-9 for these forces
    B, lo, hi, _ = GEOMETRIES[name]()
    m = B.shape[1]
    f = allocation_function(m, eps=1e-13)
    rng = np.random.default_rng(5)
    U_true = rng.uniform(0.3 * lo[:, None], 0.3 * hi[:, None], (m, 1000))
    T = B @ U_true
    U, residual, sat, conv = allocate_many(f, B, T, lo, hi)
    assert np.all(conv == 1) and np.all(sat == 0)
    assert np.all(U >= lo[:, None]) and np.all(U <= hi[:, None])
    assert np.abs(B @ U - T).max() <= 1e-9
    assert residual.max() <= 1e-9


def test_inside_the_attainable_set_the_default_is_the_regularized_solution():
    # no limit active: the closed form (B'B + eps I)^-1 B' tau of the default problem
    B, lo, hi, _ = rov_geometry()
    f = allocation_function(8)
    T = B @ np.random.default_rng(6).uniform(0.3 * lo[:, None], 0.3 * hi[:, None], (8, 200))
    U, residual, sat, conv = allocate_many(f, B, T, lo, hi)
    closed = np.linalg.solve(B.T @ B + DEFAULT_EPS * np.eye(8), B.T @ T)
    assert np.all(conv == 1) and np.all(sat == 0)
    assert np.abs(U - closed).max() <= 1e-8 * (hi - lo).max()
    assert residual.max() <= DEFAULT_EPS * np.abs(T).max() / np.linalg.svd(B, compute_uv=False)[-1] ** 2


@pytest.mark.parametrize("stretch", [1.0, 1.5])
def test_a_force_at_a_vertex_of_the_box(geometry, stretch):
    _, B, lo, hi, _, f = geometry
    vertex = np.where(np.arange(B.shape[1]) % 2 == 0, lo, hi)
    tau = stretch * (B @ vertex)
    U, residual, sat, conv = allocate_many(f, B, tau[:, None], lo, hi)
    assert_matches_reference(B, tau[:, None], lo, hi, U, conv)
    if stretch == 1.0:  # attainable: reached to the regularization's bias
        assert residual[0, 0] <= 1e-4 * np.linalg.norm(tau)


def test_remus_has_rank_3_and_most_forces_are_unattainable():
    B, lo, hi, scale = remus_geometry()
    assert np.linalg.matrix_rank(B) == 3
    T = random_forces(np.random.default_rng(7), scale, 200)
    _, residual, _, _ = allocate_many(allocation_function(3), B, T, lo, hi)
    assert np.mean(residual > 1e-3) > 0.9


def test_the_iteration_bound_is_flagged_and_the_command_stays_in_the_box():
    B, lo, hi, scale = rov_geometry()
    T = random_forces(np.random.default_rng(8), 3 * scale, 500)
    U, _, _, conv = allocate_many(allocation_function(8, iterations=1), B, T, lo, hi)
    assert np.any(conv == 0)
    assert np.all(U >= lo[:, None]) and np.all(U <= hi[:, None])
    U_full, _, _, conv_full = allocate_many(allocation_function(8), B, T, lo, hi)
    assert np.all(conv_full == 1)
    done = conv[0] == 1  # converged early: the minimizer, as with the full bound (to its conditioning)
    assert np.abs(U[:, done] - U_full[:, done]).max() <= 1e-8 * (hi - lo).max()


def test_weights_are_those_of_the_reference():
    B, lo, hi, scale = rov_geometry()
    w = (1.0, 2.0, 0.5, 3.0, 1.0, 0.2)
    f = allocation_function(8, weights=w)
    T = random_forces(np.random.default_rng(9), scale, 200)
    U, _, _, conv = allocate_many(f, B, T, lo, hi)
    ref = np.column_stack([reference(B, T[:, k], lo, hi, weights=w) for k in range(T.shape[1])])
    assert np.all(conv == 1) and np.abs(U - ref).max() <= 1e-8 * (hi - lo).max()


def test_names_and_default_iterations():
    f = allocation_function(3)
    assert f.name() == "allocate"
    assert f.name_in() == ["B", "tau_q", "u_min", "u_max"]
    assert f.name_out() == ["u", "residual", "saturated", "converged"]
    assert default_iterations(8) >= 8


@pytest.mark.parametrize("kwargs", [dict(m=0), dict(m=2.5), dict(m=3, eps=0.0), dict(m=3, eps=float("nan")),
                                    dict(m=3, weights=(1, 1, 1)), dict(m=3, weights=(1, 1, 1, 1, 1, -1)),
                                    dict(m=3, iterations=0)])
def test_bad_arguments_are_refused(kwargs):
    with pytest.raises(AllocationError):
        allocation_function(**kwargs)


# ----- the generated C ----------------------------------------------------------

CC = shutil.which("cc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler (cc) on PATH: the generated C is not checked")


@pytest.fixture(scope="module", params=[*sorted(GEOMETRIES), "rov8, B folded in"])
def generated(tmp_path_factory, request):
    """The allocation's C for a geometry, compiled with the exported
    controller's strict flags (``-ffp-contract=off``) into a shared library."""
    if CC is None:
        pytest.skip("no C compiler (cc) on PATH: the generated C is not checked")
    name = request.param.split(",")[0]
    B, lo, hi, scale = GEOMETRIES[name]()
    out = tmp_path_factory.mktemp(f"allocation_c_{name}")
    f = constant_B(B, "allocate") if "folded" in request.param else allocation_function(B.shape[1])
    cg = ca.CodeGenerator("allocate.c", {"with_header": True, "verbose": False})
    cg.add(f)
    cg.generate(str(out) + "/")
    obj, so = out / "allocate.o", out / "allocate.so"
    run_compiler([*GENERATED_C_FLAGS, "-fPIC", "-c", str(out / "allocate.c"), "-o", str(obj)])
    run_compiler(["-shared", str(obj), "-o", str(so), "-lm"])
    return f, out, obj, so, (B, lo, hi, scale)


@needs_cc
def test_generated_c_has_no_heap(generated):
    _, out, obj, _, _ = generated
    text = (out / "allocate.c").read_text()
    assert "#error" not in text
    assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text)
    undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout
    assert not re.search(r"\b(malloc|calloc|realloc|free)\b", undefined), undefined


@needs_cc
def test_generated_c_equals_the_vm_bit_for_bit(generated):
    f, _, _, so, (B, lo, hi, scale) = generated
    rng = np.random.default_rng(2026)
    n, m = 1000, B.shape[1]
    Bs = np.tile(B, (1, n)) * rng.uniform(0.5, 2, (6, m * n))  # geometries, forces and limits all vary
    T = random_forces(rng, scale, n)
    L = np.tile(lo[:, None], (1, n)) * rng.uniform(0.1, 1.5, (m, n))
    Hi = np.tile(hi[:, None], (1, n)) * rng.uniform(0.1, 1.5, (m, n))
    c = ca.external("allocate", str(so))
    vm, via_c = f.map(n)(Bs, T, L, Hi), c.map(n)(Bs, T, L, Hi)
    assert np.mean(np.array(vm[2]).max(axis=0)) > 0.3  # many inputs saturate some actuator
    for a, b in zip(vm, via_c):
        assert np.array_equal(np.array(a), np.array(b))


def test_the_operation_count_of_a_conditional_is_its_longest_case():
    """The manifest's ``instructions`` (`auvsym.control_law.operation_count`):
    one case of a ``Function.conditional`` runs, so the longest one counts,
    and a Function called twice counts twice."""
    from auvsym.control_law import operation_count
    x = ca.SX.sym("x")
    short = ca.Function("short", [x], [2 * x])
    long = ca.Function("long", [x], [ca.sin(x) * ca.cos(x) + ca.exp(x) - x * x])
    sw = ca.Function.conditional("sw", [long], short)
    c, y = ca.MX.sym("c"), ca.MX.sym("y")
    f = ca.Function("f", [c, y], [sw(c, y) + sw(c, 2 * y)])
    assert long.n_instructions() > short.n_instructions()
    assert operation_count(f) == 2 * long.n_instructions()
    # the allocation of 8 thrusters: its longest path, every step of both iterations run
    B, lo, hi, _ = rov_geometry()
    n = operation_count(allocation_function(8, B=B))
    assert 10_000 < n < 40_000
