"""The state layout of the fleet step (`auvsym.fleet_step`).

The step's state ``z`` is one vector of named consecutive slices: the
motion (``x``, the quantizers' ``q``, the observers' ``obs``, the step count
``k``), the running maxima and counters, the numbers of `PARAMS` (read from
the state, not compiled into the code), the load counters (`auvsym.channel_load`)
and V3's accounting (`auvsym.lyapunov_jumps`). It splits in two: the
`DYNAMICS` slices, which the next state of the motion depends on, and the
record's (everything else: the Lyapunov functions' accounting, metrics,
load counters), which read the dynamics' output ``u`` and feed nothing
back. `StateLayout` holds the slices of both and of ``u``.
"""

import casadi as ca
import numpy as np

from .control_law import GAINS
from . import lyapunov_jumps
from .quantizers import HYSTERESIS_CONSTANTS, LOG_CONSTANTS
from .summary import METRICS

__all__ = ["PARAMS", "PARAMS_GAINS", "PARAMS_BAND", "DYNAMICS", "StateLayout", "layout", "take"]

#: The numbers of a scenario that `auvsym.fleet_step.FleetStep` reads from
#: the state's ``params`` slice instead of its code: the controllers' gains
#: (with the input quantizer's delta and u_min = tau_min), the measurement
#: quantizer's sigma and u0, and what each quantizer derives from them
#: (`auvsym.quantizers.MeasurementQuantizer.constants`,
#: `auvsym.quantizers.InputQuantizer.constants`: computed once, not at every
#: step). Scenarios that differ only in them (a sweep over sigma, delta or a
#: gain) share one compiled chunk.
PARAMS = (*GAINS, "sigma", "u0", *LOG_CONSTANTS, *HYSTERESIS_CONSTANTS)
#: Where the measurement quantizer's numbers start in `PARAMS` (the gains before).
PARAMS_GAINS = len(GAINS)
#: Where the input quantizer's constants start in `PARAMS`.
PARAMS_BAND = len(PARAMS) - len(HYSTERESIS_CONSTANTS)

#: The state slices of the motion (`auvsym.fleet_step.FleetStep._dynamics`);
#: the others, which nothing in the motion reads, are the record's.
DYNAMICS = ("x", "q", "obs", "k", "tau_peak", "switches", "bad", "params", "act", "sat_count", "sat_run",
            "sat_longest", "residual_max", "unconverged", "links")


def layout(sizes):
    """``{name: slice}`` of consecutive pieces of the given sizes."""
    out, k = {}, 0
    for name, size in sizes:
        out[name] = slice(k, k + size)
        k += size
    return out


def take(z, slices):
    """The pieces `slices` of `z` (MX or array), concatenated in order."""
    pieces = [z[sl] for sl in slices]
    return ca.vertcat(*pieces) if isinstance(z, ca.MX) else np.concatenate(pieces)


class StateLayout:
    """The slices of the step's state, of its two parts and of ``u``.

    Parameters
    ----------
    n : int
        Agents.
    n_obs : int
        Size of the observers' state (0 without distributed observers).
    n_edges : int
        Directed edges.
    links : int
        Links with load counters (the directed edges under the logarithmic
        quantizer, else 0).
    distributed : bool
        Whether the controllers get the distributed observers' estimates.
    actuators : int
        Actuator entries per agent (`auvsym.actuation.padded_size`; 0 under
        the paper's ideal actuation): the actuators' states ``act``, their
        saturation counters (steps saturated, the current and the longest
        saturated run), the largest allocation residual and the count of
        allocations that did not converge, per agent.
    link_state : int
        The state of every link of an acoustic channel (`auvsym.links`,
        ``LINK_SIZE`` per directed edge; 0 under the ideal link).
    """

    def __init__(self, n, n_obs, n_edges, links, distributed, actuators=0, link_state=0):
        # z = [x (12n), q (6n), obs, k, tau_peak (6n), switches (6n), ss maxima (5), first step out of
        # bounds (-1: none), the numbers of `PARAMS` (carried unchanged), then the load counters
        # (`auvsym.channel_load`) and the accounting of V3's jumps (`auvsym.lyapunov_jumps`)]
        sizes = [("x", 12 * n), ("q", 6 * n), ("obs", n_obs), ("k", 1), ("tau_peak", 6 * n),
                 ("switches", 6 * n), ("ss", len(METRICS)), ("bad", 1), ("params", len(PARAMS)),
                 ("act", actuators * n), ("sat_count", actuators * n), ("sat_run", actuators * n),
                 ("sat_longest", actuators * n), ("residual_max", n if actuators else 0),
                 ("unconverged", n if actuators else 0), ("links", link_state),
                 ("msg_prev", 3 * links), ("msg_count", links), ("msg_min", links), ("msg_max", links),
                 ("tau_prev", 6 * n), ("tau_changes", 6 * n), ("sw_last", 6 * n), ("sw_longest", 6 * n),
                 ("c_prev", 3 * n), ("refs_prev", 9 * n if distributed else 0), ("force_prev", 6 * n),
                 ("v3", len(lyapunov_jumps.STATE))]
        self.slices = layout(sizes)
        self.nz = sum(size for _, size in sizes)
        size = dict(sizes)
        self.dynamics_slices = layout([(name, size[name]) for name in DYNAMICS])
        self.record_slices = layout([(name, s) for name, s in sizes if name not in DYNAMICS])
        self.nzd = sum(size[name] for name in DYNAMICS)
        self.nzr = self.nz - self.nzd
        #: what the record reads of a step, in order (the dynamics' output u)
        self.u_slices = layout([("k", 1), ("x", 12 * n), ("q_prev", 6 * n), ("c", 3 * n),
                                ("refs", 9 * n if distributed else 0), ("force", 6 * n), ("tau", 6 * n),
                                ("q", 6 * n), ("sent", 3 * n_edges), ("e_v", 6 * n), ("gains", len(GAINS)),
                                ("u_cmd", actuators * n), ("u_act", actuators * n),
                                ("saturated", actuators * n), ("residual", n if actuators else 0)])
        self.nu = sum(sl.stop - sl.start for sl in self.u_slices.values())

    def dynamics_state(self, z):
        """The `DYNAMICS` slices of a state `z` (MX or array), in order."""
        return take(z, [self.slices[name] for name in DYNAMICS])

    def record_state(self, z):
        """The record's slices of a state `z` (MX or array), in order (`record_slices`)."""
        return take(z, [self.slices[name] for name in self.record_slices])

    def join_state(self, zd, zr):
        """The state `z` of the dynamics part `zd` and the record part `zr` (MX or arrays)."""
        parts = {**{name: zd[sl] for name, sl in self.dynamics_slices.items()},
                 **{name: zr[sl] for name, sl in self.record_slices.items()}}
        pieces = [parts[name] for name in self.slices]
        return ca.vertcat(*pieces) if isinstance(zd, ca.MX) else np.concatenate(pieces)
