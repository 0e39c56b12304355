"""Issue 16, part 3: the jumps of V3 along a run (`auvsym.lyapunov_jumps`).

The accounting's flow is the trapezoidal integral of a derived V3_dot, its
jumps the changes of V3 where the held inputs change; they must add up to
V3(end) - V3(0) to the trapezoid's O(dt^2)."""

import dataclasses

import numpy as np
import pytest

from auvsym import app
from auvsym.scenario import load_scenario

# its module fixtures are computed once: every test of the module on one xdist worker
pytestmark = pytest.mark.xdist_group("lyapunov_jumps")


def _jumps(sc, dt, duration=0.3):
    return app.simulate(sc, duration=duration, dt=dt).summary.v3_jumps


@pytest.fixture(scope="module")
def paper_runs():
    sc = load_scenario("paper")
    return [_jumps(sc, dt) for dt in (1e-4, 5e-5)]


def test_flow_plus_jumps_is_the_change_of_V3(paper_runs):
    """V3(end) - V3(0) = flow + jumps to the integration tolerance, and the
    residual is the trapezoid's: halving dt divides it by about 4 (2nd order).
    A missed jump would leave it at the jump's size, thousands here."""
    coarse, fine = paper_runs
    for j in (coarse, fine):
        # the paper's run does jump, by a lot (the 1e3: regression pin: copied from auvsym's output, not an
        # independent oracle)
        assert j["jumps"] > 0 and j["jump_increase"] > 1e3
        # 1e-4 of the total flow: the trapezoid's error at dt = 1e-4 on V3_dot's fast transient
        assert abs(j["residual"]) < 1e-4 * abs(j["flow_change"])
        assert j["V3_end"] - j["V3_start"] == pytest.approx(j["flow_change"] + j["jump_change"] + j["residual"],
                                                            rel=1e-12, abs=1e-9)
    # order 2: 4 in theory, 3..5 for the different switching sequences of the two dts
    assert 3 < coarse["residual"] / fine["residual"] < 5


def test_jumps_are_the_recorded_steps(tmp_path):
    """The record's running jump sum and count end at the summary's, and
    V3's record agrees with the accounting's start and end."""
    sc = load_scenario("paper")
    r = app.simulate(sc, duration=0.3, save_every=1)
    j, d = r.summary.v3_jumps, r.data
    assert d["V3_jumps"][-1] == j["jumps"]
    assert d["V3_jump_total"][-1] == pytest.approx(j["jump_change"], rel=1e-12)
    # the record's V3 uses the controller's e_v, the accounting the paper's alpha: the same law here
    assert d["V3"][0] == pytest.approx(j["V3_start"], rel=1e-12)
    assert d["V3"][-1] == pytest.approx(j["V3_end"], rel=1e-12)
    assert np.all(np.diff(d["V3_jumps"]) >= 0)
    assert j["largest_jump"] <= j["jump_increase"]


@pytest.mark.parametrize("which", ["distributed", "unquantized"])
def test_accounting_adds_up_with_observers_and_without_quantizer(which):
    """With the distributed observers the estimates jump too (every period),
    without the log quantizer the consensus does (sampled and held): the
    accounting must still add up to the trapezoid's tolerance."""
    from auvsym.scenario import MeasurementQuantizer, ObserverSettings
    sc = load_scenario("paper")
    if which == "distributed":
        agents = tuple(dataclasses.replace(a, pinned=i == 0) for i, a in enumerate(sc.agents))
        sc = sc.with_changes(agents=agents, observer=ObserverSettings("distributed", 1.0))
    else:
        sc = sc.with_changes(measurement=MeasurementQuantizer("none", 0.0, sc.measurement.u0))
    j = _jumps(sc, 1e-4, duration=0.2)
    steps = round(0.2 / 1e-4)
    assert j["jumps"] == steps - 1  # the held inputs change at every sample after the first
    assert abs(j["residual"]) < 1e-4 * abs(j["flow_change"])
