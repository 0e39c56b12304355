"""The controller as an FMI 2.0 Co-Simulation FMU, for Modelica tools,
Simulink's FMU block, OMSimulator and FMPy.

`controller_fmu` packs the generated C of one agent's controller (double
precision: bit for bit the CasADi VM), the actuators' hysteresis quantizer
(eq. 9, its state kept inside the FMU), an FMI 2.0 wrapper written for it
(``templates/fmi2/controller_model.c`` and ``fmi2_common.c``, with the standard's own headers,
2-clause BSD) and ``modelDescription.xml``:

* inputs: SPEC section 6's inputs without the gains, one scalar each, named
  by FMI's structured convention (``eta[1]``, ``att_ref[9]``), with units and
  descriptions;
* parameters: the six gains, tunable, starting at the scenario's;
* outputs: ``tau``, ``e_v``, ``alpha`` and the quantized command ``q_tau``,
  discrete: computed at each communication point from the inputs set there
  and held over the step (the control period is the communication step).

The archive holds ``binaries/linux64/<model>.so`` and ``sources/`` (every C
file, so that a user on another platform builds it), and is written
atomically.
"""

import io
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import casadi as ca

import auvsym
from auvsym.actuation import actuator_layers
from auvsym.control_law import GAINS, INPUTS, OUTPUTS
from auvsym.files import atomic_write
from auvsym.integrators import FIXED_STEP
from auvsym.validation import c_comment_text
from auvsym.toolchain import C_FLAGS, GENERATED_C_FLAGS, run_compiler

from .generate import CodegenError, fill_template, generate

__all__ = ["controller_fmu", "plant_fmu", "controller_variables", "plant_variables", "FMU_OUTPUTS"]

_TEMPLATES = Path(__file__).parent / "templates" / "fmi2"
_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
#: The FMU's outputs: SPEC section 6's and the quantized command.
FMU_OUTPUTS = tuple(OUTPUTS) + (("q_tau", 6, "N, N m", "the quantized command q(tau) of eq. (9), to the actuators"),)

#: Units per element of each input and output (FMI unit names, defined in the file).
_UNITS = {"eta": ["m"] * 3 + ["rad"] * 3, "nu": ["m/s"] * 3 + ["rad/s"] * 3, "consensus": ["m"] * 3,
          "consensus_rate": ["m/s"] * 3, "ref": ["m"] * 3 + ["m/s"] * 3 + ["m/s2"] * 3,
          "att_ref": ["rad"] * 3 + ["rad/s"] * 3 + ["rad/s2"] * 3, "offset": ["m"] * 3,
          "tau": ["N"] * 3 + ["N.m"] * 3, "e_v": ["m/s"] * 3 + ["rad/s"] * 3, "alpha": ["m/s"] * 3 + ["rad/s"] * 3,
          "q_tau": ["N"] * 3 + ["N.m"] * 3}
#: SI base-unit exponents of each unit (FMI's BaseUnit).
_BASE = {"m": {"m": 1}, "rad": {"rad": 1}, "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1},
         "m/s2": {"m": 1, "s": -2}, "rad/s2": {"rad": 1, "s": -2}, "N": {"kg": 1, "m": 1, "s": -2},
         "N.m": {"kg": 1, "m": 2, "s": -2}}
_GAIN_DOC = {"k_e1": "position gain of the virtual control (18)", "k_e2": "attitude gain of (31)",
             "k_ev": "velocity-error gain of (49)", "epsilon": "width of the robust term's tanh in (49)",
             "delta": "the hysteresis quantizer's delta, compensated in (49)",
             "tau_min": "the hysteresis quantizer's u_min, compensated in (49)"}


#: The unit of an actuator's command, by its type (a channel: that of its generalized force).
_ACTUATOR_UNIT = {"thruster": "N", "propeller": "N", "fin": "rad"}


def _actuator_units(layer):
    return [_ACTUATOR_UNIT.get(a.kind) or ("N" if a.channel < 3 else "N.m") for a in layer.actuators]


def controller_variables(layer=None):
    """``[(name, value reference, causality, variability, unit, description)]``
    in value-reference order: inputs, gains, outputs (with `layer`, an
    `auvsym.actuation.ActuatorLayer`, the actuators' commands last)."""
    rows, vr = [], 0
    for name, size, _, meaning in INPUTS:
        if name == "gains":
            continue
        for k in range(size):
            rows.append((f"{name}[{k + 1}]", vr, "input", "continuous", _UNITS[name][k], f"{meaning}, element {k + 1}"))
            vr += 1
    for g in GAINS:
        rows.append((g, vr, "parameter", "tunable", None, _GAIN_DOC[g]))
        vr += 1
    for name, size, _, meaning in FMU_OUTPUTS:
        for k in range(size):
            rows.append((f"{name}[{k + 1}]", vr, "output", "discrete", _UNITS[name][k], f"{meaning}, element {k + 1}"))
            vr += 1
    if layer is not None:
        for k, (a, unit) in enumerate(zip(layer.actuators, _actuator_units(layer))):
            rows.append((f"u_cmd[{k + 1}]", vr, "output", "discrete", unit,
                         f"command of actuator {k + 1} ({a.kind} {c_comment_text(a.name)}), the allocation of q_tau"))
            vr += 1
    return rows


def _model_description(prefix, guid, dt, rows, starts, what):
    """``modelDescription.xml`` of the variables `rows` (`controller_variables`)."""
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": f"{prefix}", "guid": guid, "description": what["description"],
        "generationTool": f"auvsym {auvsym.__version__}", "variableNamingConvention": "structured",
        "numberOfEventIndicators": "0"})
    ET.SubElement(root, "CoSimulation", {"modelIdentifier": prefix, "canHandleVariableCommunicationStepSize":
                                         what.get("variable_step", "true"),
                                         "canNotUseMemoryManagementFunctions": "false"})
    units = ET.SubElement(root, "UnitDefinitions")
    for u, base in _BASE.items():
        ET.SubElement(ET.SubElement(units, "Unit", {"name": u}), "BaseUnit", {k: str(v) for k, v in base.items()})
    ET.SubElement(root, "DefaultExperiment", {"startTime": "0", "stepSize": repr(float(dt))})
    variables = ET.SubElement(root, "ModelVariables")
    outputs = []
    for index, (name, vr, causality, variability, unit, doc) in enumerate(rows, start=1):
        attrs = {"name": name, "valueReference": str(vr), "causality": causality, "variability": variability,
                 "description": doc}
        if causality == "parameter":
            attrs["initial"] = "exact"
        v = ET.SubElement(variables, "ScalarVariable", attrs)
        real = {} if unit is None else {"unit": unit}
        if causality in ("input", "parameter"):
            real["start"] = repr(float(starts[vr]))
        if causality == "output":
            outputs.append(index)
        ET.SubElement(v, "Real", real)
    structure = ET.SubElement(root, "ModelStructure")
    for kind in ("Outputs", "InitialUnknowns"):  # every output, calculated from the inputs at a communication point
        block = ET.SubElement(structure, kind)
        for index in outputs:
            ET.SubElement(block, "Unknown", {"index": str(index)})
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _wrapper_template(model):
    """The model's part of a wrapper (``templates/fmi2/<model>``) followed by
    the FMI functions all auvsym FMUs share (``fmi2_common.c``)."""
    return (_TEMPLATES / model).read_text() + "\n" + (_TEMPLATES / "fmi2_common.c").read_text()


def controller_fmu(scenario, path, agent=0, prefix="auvsym_controller"):
    """Write the FMU of agent `agent`'s controller to `path` (module docstring).

    Returns
    -------
    pathlib.Path
    """
    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="auvsym-fmu-") as tmp:
        work = Path(tmp)
        gen = generate(scenario, agent=agent, out_dir=work / "src", prefix=prefix)
        layer = actuator_layers(scenario).get(scenario.agents[agent].model.digest)
        u, q = ca.SX.sym("tau", 6), ca.SX.sym("q_prev", 6)
        quant = ca.Function(f"{prefix}_quantize", [u, q], [scenario.input.step(u, q)], ["tau", "q_prev"], ["q"])
        cg = ca.CodeGenerator(f"{prefix}_quantize.c", {"with_header": True, "verbose": False})
        cg.add(quant)
        cg.generate(str(work / "src") + "/")
        guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"auvsym:{gen.manifest['files'][f'{prefix}.c']}:"
                                    f"{scenario.digest}:{agent}")) + "}"
        inputs = [*scenario.agents[agent].eta0, *scenario.agents[agent].nu0, *[0.0] * 24, *scenario.agents[agent].offset]
        starts = inputs + [float(g) for g in scenario.gains_vector()]
        wrapper = fill_template(_wrapper_template("controller_model.c"), {
            "PREFIX": prefix, "GUARD": prefix.upper(), "AUVSYM_VERSION": auvsym.__version__,
            "SCENARIO": c_comment_text(scenario.name), "AGENT": str(agent + 1), "GUID": guid,
            "N_OUTPUTS": str(sum(s for _, s, *_ in FMU_OUTPUTS) + (layer.m if layer is not None else 0)),
            "SCENARIO_GAINS": ", ".join(repr(float(g)) for g in scenario.gains_vector()),
            "START_INPUTS": ", ".join(repr(float(x)) for x in inputs)})
        src = work / "src"
        (src / f"{prefix}_fmu.c").write_text(wrapper)
        sources = [f"{prefix}.c", f"{prefix}.h", f"{prefix}_quantize.c", f"{prefix}_quantize.h", f"{prefix}_api.c",
                   f"{prefix}_api.h", f"{prefix}_fmu.c"]
        xml = _model_description(prefix, guid, scenario.simulation.dt, controller_variables(layer), starts, {
            "description": f"auvsym controller of agent {agent + 1} of scenario {scenario.name} (SPEC section 6, "
                           f"eq. 49) with the hysteresis quantizer of eq. (9)"})
        return _package(path, work, src, prefix, sources, xml, generated=(f"{prefix}.c", f"{prefix}_quantize.c"))


def _package(path, work, src, prefix, sources, xml, generated):
    """Compile `sources` (the ``.c`` of them; `generated` are CasADi's) into
    ``binaries/linux64/<prefix>.so`` and zip it with ``modelDescription.xml``
    and ``sources/`` (with the FMI headers) to `path`, atomically."""
    for h in _HEADERS:
        (src / h).write_text((_TEMPLATES / h).read_text())
    objs = []
    for name in (n for n in sources if n.endswith(".c")):
        obj = work / (name[:-2] + ".o")
        flags = GENERATED_C_FLAGS if name in generated else C_FLAGS
        run_compiler([*flags, "-fPIC", f"-I{src}", "-c", str(src / name), "-o", str(obj)])
        objs.append(str(obj))
    so = work / f"{prefix}.so"
    run_compiler(["-shared", *objs, "-o", str(so), "-lm"])
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", xml)
        z.write(so, f"binaries/linux64/{prefix}.so")
        for name in [*sources, *_HEADERS]:
            z.write(src / name, f"sources/{name}")
    return atomic_write(path, buf.getvalue())


def plant_variables(layer=None):
    """The plant FMU's variables: its input (the applied force, or with
    `layer` the actuators' commands), the initial state (parameters) and the
    state (outputs: eta, nu, and the actuators' state), in value-reference
    order."""
    if layer is None:
        rows = [(f"force[{k + 1}]", k, "input", "continuous", _UNITS["tau"][k],
                 f"applied generalized force (body frame), element {k + 1}") for k in range(6)]
    else:
        rows = [(f"u_cmd[{k + 1}]", k, "input", "continuous", unit,
                 f"command of actuator {k + 1} ({a.kind} {c_comment_text(a.name)})")
                for k, (a, unit) in enumerate(zip(layer.actuators, _actuator_units(layer)))]
    for name, units, what in (("eta0", _UNITS["eta"], "initial pose"), ("nu0", _UNITS["nu"], "initial body velocity")):
        base = len(rows)
        rows += [(f"{name}[{k + 1}]", base + k, "parameter", "fixed", units[k], f"{what}, element {k + 1}")
                 for k in range(6)]
    outputs = [("eta", _UNITS["eta"], "pose [x y z phi theta psi] (NED, ZYX Euler)"),
               ("nu", _UNITS["nu"], "body velocity [u v w p q r]")]
    if layer is not None:
        outputs.append(("u", _actuator_units(layer), "actuator state (after its lag and limits)"))
    for name, units, what in outputs:
        base = len(rows)
        rows += [(f"{name}[{k + 1}]", base + k, "output", "continuous", units[k], f"{what}, element {k + 1}")
                 for k in range(len(units))]
    return rows


def plant_fmu(scenario, path, agent=0, prefix="auvsym_plant"):
    """Write the FMU of agent `agent`'s vehicle (its plant as auvsym's
    simulation steps it: `auvsym.plant_integration.plant_step` at the
    scenario's period, integrator and substeps) to `path`.

    Under the paper's ideal actuation the input is the generalized force
    applied; under the vehicles' actuators it is their commands (the
    controller FMU's ``u_cmd``), and the FMU keeps their state: the lag and
    limits of `auvsym.actuation.ActuatorLayer.response_function`, then its
    force, as the simulation's step applies them.

    Raises
    ------
    CodegenError
        An adaptive integrator (the FMU steps a fixed-step one), or a
        scenario with a disturbance (the FMU applies none: its input is the
        force or the commands, and a disturbance is the co-simulating
        tool's to add, not a silent difference from the simulation).
    """
    from auvsym.plant_integration import plant_step
    sim = scenario.simulation
    if sim.integrator not in FIXED_STEP:
        raise CodegenError(f"scenario {scenario.name!r}: integrator {sim.integrator!r} is adaptive; the plant FMU "
                           f"steps a fixed-step one ({', '.join(FIXED_STEP)})")
    if scenario.disturbance is not None:
        raise CodegenError(f"scenario {scenario.name!r} has a [disturbance]: the plant FMU applies none (add it in "
                           f"the tool that co-simulates it); remove the table to export the plant")
    dt, a = float(sim.dt), scenario.agents[agent]
    substeps = sim.plant_substeps(dt)
    step = plant_step(a.model, dt, sim.integrator, substeps)
    layer = actuator_layers(scenario).get(a.model.digest)
    m = 0 if layer is None else layer.m
    xs, cmd = ca.MX.sym("xs", 12 + m), ca.MX.sym("cmd", 6 if layer is None else m)
    if layer is None:
        f = ca.Function(prefix, [xs, cmd], [step(xs, cmd)], ["x", "force"], ["x_next"])
    else:
        force, u = layer.response_function(dt)(xs[6:12], cmd, xs[12:])
        f = ca.Function(prefix, [xs, cmd], [ca.vertcat(step(xs[0:12], force), u)], ["x", "u_cmd"], ["x_next"])
    with tempfile.TemporaryDirectory(prefix="auvsym-fmu-") as tmp:
        work = Path(tmp)
        src = work / "src"
        src.mkdir()
        cg = ca.CodeGenerator(f"{prefix}.c", {"with_header": True, "verbose": False})
        cg.add(f)
        cg.generate(str(src) + "/")
        start = [float(v) for v in (*a.eta0, *a.nu0)]
        guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"auvsym-plant:{(src / f'{prefix}.c').read_text()}")) + "}"
        (src / f"{prefix}_fmu.c").write_text(fill_template(_wrapper_template("plant_model.c"), {
            "PREFIX": prefix, "AUVSYM_VERSION": auvsym.__version__, "VEHICLE": c_comment_text(a.model.name),
            "SCENARIO": c_comment_text(scenario.name), "AGENT": str(agent + 1), "DT": repr(dt),
            "SUBSTEPS": str(substeps), "INTEGRATOR": c_comment_text(sim.integrator), "GUID": guid,
            "N_CMD": str(6 if layer is None else m), "N_ACT": str(m),
            "COMMAND_DOC": ("the generalized force applied (the quantized command q(tau) under the paper's ideal "
                            "actuation)" if layer is None else f"the commands of its {m} actuators (their lag, "
                                                                 f"limits and force inside)"),
            "START_STATE": ", ".join(repr(v) for v in start)}))
        xml = _model_description(prefix, guid, dt, plant_variables(layer), [0.0] * (6 if layer is None else m) + start, {
            "description": f"auvsym plant of agent {agent + 1} of scenario {scenario.name}: eqs. (1) and (3), "
                           f"{substeps} {sim.integrator} step(s) per period of {dt:g} s", "variable_step": "false"})
        return _package(path, work, src, prefix, [f"{prefix}.c", f"{prefix}.h", f"{prefix}_fmu.c"], xml,
                        generated=(f"{prefix}.c",))
