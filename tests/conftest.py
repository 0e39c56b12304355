"""Shared fixtures: the built-in vehicle, the controller Function, scenarios."""

import os

import casadi as ca
import numpy as np
import pytest

from auvsym.control_law import control_law, controller_symbols, OUTPUTS
from auvsym.scenario import load_scenario
from auvsym.vehicle import load_vehicle


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """Compiled code is cached in a directory of this test session, not the
    user's (subprocesses inherit it)."""
    os.environ["AUVSYM_CACHE"] = str(tmp_path_factory.mktemp("auvsym-cache"))
    yield os.environ["AUVSYM_CACHE"]


@pytest.fixture(scope="session")
def remus():
    return load_vehicle("remus100")


@pytest.fixture(scope="session")
def paper():
    return load_scenario("paper")


@pytest.fixture(scope="session")
def law_extended(remus):
    """The controller with its internal terms (alpha_dot, A, e1, e2) as extra outputs."""
    syms = controller_symbols()
    out = control_law(remus, *syms)
    names = [n for n, *_ in OUTPUTS] + ["alpha_dot", "A", "e1", "e2"]
    return ca.Function("law_ext", syms, [out[n] for n in names],
                       ["eta", "nu", "consensus", "consensus_rate", "ref", "att_ref", "offset", "gains"],
                       names)


def random_controller_inputs(rng, n):
    """``n`` columns of random controller inputs spread over decades, with
    |theta| < 1.4 (away from the pitch singularity)."""
    def spread(rows):
        return rng.choice([-1, 1], (rows, n)) * 10 ** rng.uniform(-4, 1.5, (rows, n))
    eta = spread(6)
    eta[3:6] = rng.uniform(-np.pi, np.pi, (3, n))
    eta[4] = rng.uniform(-1.4, 1.4, n)
    att = spread(9)
    att[1] = rng.uniform(-1.4, 1.4, n)
    gains = np.vstack([10 ** rng.uniform(-2, 1, n), 10 ** rng.uniform(-2, 1, n),
                       10 ** rng.uniform(0, 3.5, n), 10 ** rng.uniform(-3, 0, n),
                       rng.uniform(0, 0.83, n), 10 ** rng.uniform(-3, 0, n)])
    return [eta, spread(6), spread(3), spread(3), spread(9), att, spread(3), gains]
