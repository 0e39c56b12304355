"""Issue 7: the NumPy baseline of the benchmarks computes the same thing as auvsym."""

import numpy as np
import pytest

from auvsym.control_law import controller_function
from auvsym.scenario import InputQuantizer
from auvsym.simulation import simulate
from benchmarks import baseline as bl

from test_codegen import random_inputs, split


def test_controller_agrees_to_1e9(remus):
    X = random_inputs(np.random.default_rng(7), 300)
    f = controller_function(remus)
    ref = np.vstack([np.array(o) for o in f.map(300)(*split(X))]).T
    veh = bl.BaselineVehicle(remus)
    for row, r in zip(X, ref):
        args = [a.ravel() for a in split(row[None, :])]
        tau, e_v, alpha = bl.controller(veh, *args)
        got = np.r_[tau, e_v, alpha]
        # 1e-9 relative: alpha_dot by hand vs by ca.jtimes differ only in rounding
        np.testing.assert_allclose(got, r, rtol=1e-9, atol=1e-9 * np.abs(r).max())


def test_reference_by_hand_matches_auvsym(paper):
    t = np.linspace(0, 60, 13)
    ref, att = paper.reference.evaluate(t)
    for k, tk in enumerate(t):
        r, a = bl.paper_reference(tk)
        np.testing.assert_allclose(r, ref[k], atol=1e-12)
        np.testing.assert_allclose(a, att[k], atol=1e-12)


def closed_loop_difference(sc, duration, every):
    """Max relative difference of the fleet state, auvsym against the baseline."""
    from auvsym.closed_loop import FleetClosedLoop
    steps = int(round(duration / 1e-4))
    r = simulate(sc, duration=duration, save_every=every, jit=False)
    xs = bl.BaselineFleet(sc, bl.paper_reference).run(FleetClosedLoop(sc).initial_state, 1e-4, steps)
    ours = np.concatenate([np.concatenate([r.data["eta"][:, i], r.data["nu"][:, i]], axis=1)
                           for i in range(sc.n)], axis=1)
    theirs = xs[:-1:every]
    scale = np.abs(theirs).max(axis=0) + 1e-3
    return np.max(np.abs(ours - theirs) / scale)


QUANTIZED = pytest.mark.parametrize("quantized_input", [True, False], ids=["hysteresis", "no-input-quantizer"])


def scenario_for(paper, quantized_input):
    return paper if quantized_input else paper.with_changes(input=InputQuantizer("none", 0.0, 0.02))


@QUANTIZED
def test_closed_loop_agrees_over_0_1s(paper, quantized_input):
    assert closed_loop_difference(scenario_for(paper, quantized_input), 0.1, 100) <= 1e-6


@pytest.mark.slow
def test_closed_loop_agrees_over_1s(paper):
    # the acceptance horizon, ~30 s because the baseline is plain NumPy
    assert closed_loop_difference(scenario_for(paper, False), 1.0, 1000) <= 1e-6


@pytest.mark.slow
def test_closed_loop_with_hysteresis_agrees_until_a_level_flip(paper):
    # With the hysteresis quantizer the loop is sensitive to the last bit (SPEC
    # section 10): the two implementations round differently, a consensus band
    # crossing lands one step apart, and at t = 0.9293 s the roll torques
    # (-0.06605 vs -0.06803 N m) fall on different hysteresis levels; from then
    # on the trajectories part. Until well before that they agree to 1e-6.
    assert closed_loop_difference(scenario_for(paper, True), 0.5, 500) <= 1e-6


def test_v3_dot_by_hand_equals_the_verifications(paper):
    # the verification's V3_dot (ca.jtimes along the closed loop) against the
    # derivative written out by hand, on fleet samples, lower hysteresis branch
    import casadi as ca
    from auvsym.quantizers import hysteresis_branches
    from auvsym.verification import theorem1
    from auvsym.verification.lyapunov import FleetLyapunov
    from auvsym.verification.samplers import fleet_samples
    fl = FleetLyapunov(paper, theorem1(paper))
    s = fleet_samples(np.random.default_rng(3), paper, 40)
    v = fl.evaluate(s)
    fleet = bl.BaselineFleet(paper, bl.paper_reference)
    tau_fn = ca.Function("tau", [fl.loop.x, fl.loop.t],
                         [hysteresis_branches(ca.vertcat(*fl.loop.control(fl.loop.x, fl.loop.t)["tau"]),
                                              paper.input.delta, paper.input.u_min)[0]])
    m = paper.measurement
    compared = 0
    for k in range(40):
        x, t = v["x"][k], s["t"][k]
        # at a band edge of Q one ulp in e1i - e1j picks one of two adjacent
        # levels, both valid: leave those samples out, compare the rest
        rel = np.concatenate([x[12 * i:12 * i + 3] - x[12 * j:12 * j + 3] for i, j in paper.graph.edges])
        rel -= np.concatenate([np.subtract(paper.agents[i].offset, paper.agents[j].offset)
                               for i, j in paper.graph.edges])
        lg = np.log(np.abs(rel) * (1 + m.sigma) / m.u0) / np.log((1 + m.sigma) / (1 - m.sigma))
        if np.any(np.abs(lg - np.round(lg)) < 1e-9):
            continue
        compared += 1
        q_lo = np.array(tau_fn(x, t)).ravel()
        V3, V3dot = fleet.v3_dot(x, t, q_lo)
        assert V3 == pytest.approx(v["V3"][k], rel=1e-9)
        # rel 1e-7: V3_dot sums terms up to ~1e6 that cancel to its value
        assert V3dot == pytest.approx(v["V3dot_lo"][k], rel=1e-7, abs=1e-9 * v["scale54"][k])
    # most samples are off the edges (the 25: regression pin: copied from auvsym's output, not an independent oracle)
    assert compared >= 25
