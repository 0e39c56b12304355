"""Shared fixtures: the built-in vehicle, the controller Function, scenarios, a real Dask cluster."""

import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from auvsym.control_law import control_law, controller_symbols, OUTPUTS
from auvsym.scenario import load_scenario
from auvsym.vehicle import load_vehicle

DASK = shutil.which("dask") or str(Path(sys.executable).parent / "dask")
#: Set by .ci/run where it installed the Debian tools: a missing one fails its tests instead of skipping them.
REQUIRE_TOOLS = os.environ.get("AUVSYM_REQUIRE_TOOLS") == "1"


def need(tool, package):
    """Skip without the program `tool` (naming its Debian `package`); under
    AUVSYM_REQUIRE_TOOLS=1 (CI) fail instead."""
    if shutil.which(tool) is None:
        if REQUIRE_TOOLS:
            pytest.fail(f"{tool} missing, but AUVSYM_REQUIRE_TOOLS=1 (apt-get install {package})")
        pytest.skip(f"needs {tool} (Debian: apt-get install {package})")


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


# ----- real clusters ----------------------------------------------------------------

def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes on localhost (tcp),
    each worker in a working, temporary and cache directory of its own."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    workers = []
    for k in range(2):
        home = tmp_path / f"worker{k}"
        (home / "tmp").mkdir(parents=True)
        env = {**os.environ, "TMPDIR": str(home / "tmp"), "AUVSYM_CACHE": str(home / "cache")}
        p = subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                              "--local-directory", str(home / "dask")], cwd=home, env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        procs.append(p)
        workers.append(p)
    from distributed import Client
    with Client(address, timeout="30s") as c:
        c.wait_for_workers(2, timeout=60)
    yield address, workers
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait()
