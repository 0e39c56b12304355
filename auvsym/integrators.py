"""The plant integrators: the CasADi ``integrator`` plugins a simulation may
use and their options (SPEC section 10). The one list of them: the scenario
schema, the simulation and the CLI all read it here.
"""

__all__ = ["INTEGRATOR_OPTIONS", "INTEGRATORS", "FIXED_STEP"]

#: Options of each plugin. ``rk`` and ``collocation`` take one step per
#: control period (dt is small against every time constant the sampled loop
#: can track; see the sampling-period check).
INTEGRATOR_OPTIONS = {
    "rk": {"number_of_finite_elements": 1},
    # CasADi's fast_newton rootfinder generates C (its default, newton, does not: the compiled chunk
    # would not build)
    "collocation": {"number_of_finite_elements": 1, "interpolation_order": 3, "rootfinder": "fast_newton"},
    "cvodes": {"abstol": 1e-10, "reltol": 1e-10},
    "idas": {"abstol": 1e-10, "reltol": 1e-10},
}
#: The plugin names, default first.
INTEGRATORS = tuple(INTEGRATOR_OPTIONS)
#: Fixed-step plugins: expanded into one SX step, so they can be compiled.
FIXED_STEP = ("rk", "collocation")
