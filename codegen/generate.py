"""Generation, packaging and compilation of the controller's C code."""

import dataclasses
import hashlib
import keyword
import os
import re
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

import auvsym
from auvsym.actuation import actuator_layers
from auvsym.actuators import Propeller
from auvsym.control_law import (DELTA_MAX, GAIN, GAINS, INPUTS, OUTPUTS, SOLVE_ITERATIONS, controller_function,
                                 operation_count)
from auvsym.errors import AuvsymError
from auvsym.files import DEFAULT_ROOT, atomic_write, json_text, output_dir
from auvsym.kinematics import PITCH_LIMIT
from auvsym.toolchain import C_FLAGS, GENERATED_C_FLAGS, CompilerError, cached_library, find_compiler, run_compiler
from auvsym.validation import c_comment_text, check_name

from .precision import SINGLE_FLAGS, Precision, SinglePrecisionError, to_single

__all__ = ["CodegenError", "CompilerError", "GeneratedController", "generate", "compile_shared",
           "find_compiler", "validate_prefix", "check_request", "check_precision", "compile_flags",
           "in_double_text", "double_entry", "fill_template", "C_FLAGS", "GENERATED_C_FLAGS"]

_TEMPLATES = Path(__file__).parent / "templates"
_C_KEYWORDS = {"auto", "break", "case", "char", "const", "continue", "default", "do", "double", "else",
               "enum", "extern", "float", "for", "goto", "if", "inline", "int", "long", "register",
               "restrict", "return", "short", "signed", "sizeof", "static", "struct", "switch",
               "typedef", "union", "unsigned", "void", "volatile", "while", "main"}


class CodegenError(AuvsymError):
    """Bad codegen request (agent, prefix, output directory)."""


@dataclasses.dataclass(frozen=True)
class GeneratedController:
    """What `generate` wrote."""

    out_dir: Path
    prefix: str
    files: dict  #: role -> Path ("c", "h", "api_c", "api_h", "testbench", "makefile", "manifest")
    manifest: dict
    function: ca.Function
    #: ``<prefix>_allocation`` (`auvsym.actuation.ActuatorLayer.allocation_export`) under
    #: ``[actuation] model = "vehicle"``, else None
    allocation: ca.Function | None = None
    precision: Precision = Precision.DOUBLE


#: Names of the C library a controller is linked with (C99's <math.h>,
#: <stdlib.h>, <string.h>, <stdio.h>): a function of that name would
#: collide with it.
_C_LIBRARY = set("""
acos acosh asin asinh atan atan2 atanh cbrt ceil copysign cos cosh erf erfc exp exp2 expm1 fabs fdim floor
fma fmax fmin fmod frexp hypot ilogb ldexp lgamma llrint llround log log10 log1p log2 logb lrint lround modf
nan nearbyint nextafter nexttoward pow remainder remquo rint round scalbln scalbn sin sinh sqrt tan tanh
tgamma trunc isnan isinf isfinite signbit fpclassify
abort abs atexit atof atoi atol atoll bsearch calloc div exit free getenv labs llabs ldiv lldiv malloc qsort
rand realloc srand strtod strtof strtol strtold strtoll strtoul strtoull system
memchr memcmp memcpy memmove memset strcat strchr strcmp strcoll strcpy strcspn strerror strlen strncat
strncmp strncpy strpbrk strrchr strspn strstr strtok strxfrm
fclose fflush fopen fprintf fputs fread fscanf fwrite getchar printf putchar puts remove rename scanf
snprintf sprintf sscanf
""".split())
_C_LIBRARY |= {f + suffix for f in list(_C_LIBRARY) for suffix in ("f", "l")}


def validate_prefix(prefix):
    """Reject a prefix that is not a usable C identifier / CasADi function name.

    CasADi requires a letter first, then letters, digits or non-consecutive
    underscores; C keywords, ``main``, the C library's functions (``exp``,
    ``tanh``, ``memset``, ...) and CasADi's own names (``casadi``,
    ``casadi_*``: ``casadi_f0``, ``casadi_real``) are refused, since the
    generated function would collide with them.
    """
    if (not isinstance(prefix, str) or not re.fullmatch(r"[A-Za-z](?:[A-Za-z0-9]|_(?!_))*", prefix)
            or prefix.endswith("_") or prefix in _C_KEYWORDS or prefix in ("jac", "hess", "null")
            or keyword.iskeyword(prefix) or len(prefix) > 48):
        raise CodegenError(f"prefix {prefix!r}: must be a C identifier of at most 48 characters: a letter, "
                           f"then letters, digits or single underscores (not ending in '_'), not a C keyword")
    if prefix in _C_LIBRARY or prefix == "casadi" or prefix.startswith("casadi_"):
        raise CodegenError(f"prefix {prefix!r}: collides with "
                           f"{'a function of the C library' if prefix in _C_LIBRARY else 'CasADi names'} "
                           f"the controller is built with; choose another name")
    return prefix


def check_request(scenario, agent, prefix):
    """Raise `CodegenError` unless `agent` (0-based) is an agent of
    `scenario` and `prefix` a usable name (`validate_prefix`): before any
    output directory is created."""
    if not (isinstance(agent, int) and 0 <= agent < scenario.n):
        raise CodegenError(f"agent {agent + 1 if isinstance(agent, int) else agent}: scenario "
                           f"{scenario.name!r} has agents 1..{scenario.n}")
    validate_prefix(prefix)


def generate(scenario, agent=0, out_dir=None, prefix="auvsym_controller", controller=None, precision="double"):
    """Write the C controller of agent `agent` (0-based) of `scenario`: the
    paper's law for that agent's vehicle, or a user's `controller`
    (`auvsym.user_controller.UserController`, its interface checked when it
    was loaded) under the C name `prefix`, in `precision` (``"double"``, or
    ``"single"``: `codegen.precision`, every real a float and every
    operation float arithmetic, with ``<prefix>_in_double.c`` for a double
    host such as CasADi's ``external``).

    Files (``<prefix>`` = `prefix`): ``<prefix>.c``, ``<prefix>.h`` (CasADi),
    ``<prefix>_api.c``, ``<prefix>_api.h``, ``<prefix>_testbench.c``,
    ``Makefile`` and ``manifest.json``. Generation is deterministic (no dates,
    no paths in the files). Files are written under temporary names and
    renamed into place, ``manifest.json`` last, so an interrupted run leaves
    no manifest next to partial code.

    Raises
    ------
    CodegenError
        Agent out of range, invalid prefix, or an output directory that
        cannot be created or written.
    """
    check_request(scenario, agent, prefix)
    precision = check_precision(precision)
    gains = scenario.gains_vector()
    if not np.isfinite(gains).all():
        raise CodegenError(f"scenario {scenario.name!r}: gains {gains.tolist()} are not all finite")
    for what, name in (("scenario", scenario.name), ("vehicle", scenario.agents[agent].model.name)):
        reason = check_name(name)
        if reason:  # a Scenario built in Python skips the file validation
            raise CodegenError(f"{what} name {name!r}: {reason}")
    out = Path(out_dir) if out_dir is not None else Path(DEFAULT_ROOT) / scenario.name / "codegen"
    with output_dir(out):
        return _generate(scenario, agent, out, prefix, gains, controller, precision)


def check_precision(precision):
    """`precision` as a `Precision`, or `CodegenError` naming the choices."""
    try:
        return Precision(precision)
    except ValueError:
        raise CodegenError(f"precision {precision!r}: must be one of "
                           f"{', '.join(p.value for p in Precision)}") from None


def _renamed(f, name):
    """`f` called from a Function named `name` with SPEC section 6's names:
    the C symbol is then `name`, whatever `f` was called when saved."""
    args = [ca.MX.sym(n, size) for n, size, *_ in INPUTS]
    return ca.Function(name, args, f.call(args), [n for n, *_ in INPUTS], [n for n, *_ in OUTPUTS])


def _generate(scenario, agent, out, prefix, gains, controller=None, precision=Precision.DOUBLE):
    vehicle = scenario.agents[agent].model
    f = (controller_function(vehicle, name=prefix, precision=precision.value) if controller is None
         else _renamed(controller.function, prefix))
    if precision is Precision.SINGLE:
        f = _expanded(f)
    texts = {}
    what = "the controller" if controller is None else f"controller file {str(controller.path)!r}"
    plugin = _plugin_inside(f)
    if plugin:  # CasADi would write "#error Code generation not supported" into the C
        raise CodegenError(f"{what}: CasADi cannot generate C for it (it calls {plugin}); a controller for C "
                           f"must be built of SX/MX expressions, without integrators or solver plugins")
    # the layer the run and the checks use (built once: its allocation Function is the costly part)
    layer = actuator_layers(scenario).get(vehicle.digest)
    alloc = None if layer is None else layer.allocation_export(f"{prefix}_allocation")
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{prefix}.c", {"with_header": True, "verbose": False,
                                              "casadi_real": precision.c_type})
        try:
            cg.add(f)
            if alloc is not None:
                cg.add(alloc)
            cg.generate(tmp + os.sep)  # a directory prefix: the working directory is left alone
        except RuntimeError as exc:
            first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
            raise CodegenError(f"{what}: CasADi cannot generate C for it ({first[:200]})") from None
        texts[f"{prefix}.c"] = (Path(tmp) / f"{prefix}.c").read_text()
        if "#error" in texts[f"{prefix}.c"]:
            raise CodegenError(f"{what}: CasADi cannot generate C for a part of it (its C holds an #error)")
        texts[f"{prefix}.h"] = (Path(tmp) / f"{prefix}.h").read_text()
    single = precision is Precision.SINGLE
    if single:
        texts[f"{prefix}.c"] = _single_text(texts[f"{prefix}.c"], what)
    operations = operation_count(f)  # after the C: a Function CasADi cannot generate is refused there

    subst = _substitutions(scenario, vehicle, f, prefix, gains, precision, texts[f"{prefix}.c"], operations,
                           allocation_texts(prefix, layer, alloc))
    for template, name in (("api.h", f"{prefix}_api.h"), ("api.c", f"{prefix}_api.c"),
                           ("testbench.c", f"{prefix}_testbench.c"), ("Makefile", "Makefile")):
        texts[name] = fill_template((_TEMPLATES / template).read_text(), subst)
        if single and name.endswith(".c"):  # auvsym's own C: fabs, 0.0 and 1.0 of the API
            texts[name] = to_single(texts[name])
    if single:
        texts[f"{prefix}_in_double.c"] = in_double_text(prefix, [f] + ([alloc] if alloc is not None else []))

    manifest = _manifest(scenario, agent, vehicle, f, operations, prefix, texts, controller, precision)
    manifest["actuation"] = _actuation_manifest(scenario, prefix, layer, alloc)
    texts["manifest.json"] = json_text(manifest, sort_keys=True)
    files = {}
    for name, text in texts.items():  # manifest.json is last: dicts keep insertion order
        files[name] = atomic_write(out / name, text)
    roles = {"c": f"{prefix}.c", "h": f"{prefix}.h", "api_c": f"{prefix}_api.c",
             "api_h": f"{prefix}_api.h", "testbench": f"{prefix}_testbench.c", "makefile": "Makefile",
             "manifest": "manifest.json", **({"in_double": f"{prefix}_in_double.c"} if single else {})}
    return GeneratedController(out_dir=out, prefix=prefix, files={r: out / n for r, n in roles.items()},
                               manifest=manifest, function=f, allocation=alloc, precision=precision)


_PRECISION_DOC = {
    Precision.DOUBLE: "double. Compiled without FMA contraction (-ffp-contract=off), the C computes bit for\n"
                      " * bit what the CasADi virtual machine computes (SPEC section 10).",
    Precision.SINGLE: "single. Every real is a float and every operation float arithmetic (the float\n"
                      " * forms of the math functions, float constants): no double is left for an FPU\n"
                      " * without double support to emulate. manifest.json says what float costs.",
}


def _real_bytes(precision):
    return 8 if precision is Precision.DOUBLE else 4


def _literal(x, precision):
    """`x` as a C literal of `precision` (the shortest text that round-trips)."""
    if precision is Precision.DOUBLE:
        return repr(float(x))
    return f"{np.format_float_positional(np.float32(x), unique=True, trim='0')}f"


def in_double_text(prefix, functions):
    """``<prefix>_in_double.c``: each single-precision `functions` (CasADi
    Functions generated into ``<prefix>.c``) behind CasADi's external-function
    ABI in double, as ``<name>_in_double``: the inputs rounded to float, the
    float function called, its outputs widened. For a double host: CasADi's
    ``external`` (the closed loop with the float C in it), a double
    simulation. Its work memory is on its own stack."""
    parts = [f"/* {prefix}_in_double.c -- the single-precision controller called from double: each\n"
             f" * function of {prefix}.c as NAME_in_double, with CasADi's external-function ABI in double\n"
             f" * (inputs rounded to float, outputs widened exactly). Generated by auvsym "
             f"{auvsym.__version__}. */\n",
             f'#include "{prefix}.h"\n']
    template = (_TEMPLATES / "in_double.c").read_text()
    template = template[template.index("*/\n") + 3:]  # the template's own comment stays out
    for fn in functions:
        nin, nout = fn.n_in(), fn.n_out()
        parts.append("\n" + fill_template(template, {
            "NAME": fn.name(), "NIN": str(nin), "NOUT": str(nout),
            "NNZ_IN": ", ".join(str(fn.nnz_in(k)) for k in range(nin)),
            "NNZ_OUT": ", ".join(str(fn.nnz_out(k)) for k in range(nout)),
            "TOTAL_IN": str(sum(fn.nnz_in(k) for k in range(nin))),
            "TOTAL_OUT": str(sum(fn.nnz_out(k) for k in range(nout)))}))
    return "".join(parts)


def _substitutions(scenario, vehicle, f, prefix, gains, precision, c_text, operations, allocation):
    """The placeholders of the templates (`fill_template`)."""
    single = precision is Precision.SINGLE
    # text from the scenario and vehicle files reaches the C only as validated
    # names, escaped for a comment once more (defence in depth)
    return {
        "PREFIX": prefix, "GUARD": prefix.upper(), "VEHICLE": c_comment_text(_vehicle_label(scenario, vehicle)),
        "SCENARIO": c_comment_text(scenario.name),
        "AUVSYM_VERSION": auvsym.__version__, "PITCH_LIMIT": _literal(PITCH_LIMIT, precision),
        "DELTA_MAX": _literal(DELTA_MAX, precision),
        "SCENARIO_GAINS": ", ".join(_literal(g, precision) for g in gains),
        "STACK_BYTES": str(_real_bytes(precision) * (_stack_doubles(c_text) + f.sz_w() + 1)),
        "REAL": precision.c_type, "PRECISION": precision.value, "DIGITS": str(precision.digits),
        "PRECISION_DOC": _PRECISION_DOC[precision], "PRECISION_FLAGS": "".join(" " + w for w in SINGLE_FLAGS) if single else "",
        "OPERATIONS": str(operations), "SOLVE_STEPS": str(SOLVE_ITERATIONS),
        "GAINS": " ".join(GAINS), "N_GAINS": str(len(GAINS)),
        "GAIN_INDEX": "\n".join(f"#define {prefix.upper()}_GAIN_{name.upper()} {k}" for k, name in enumerate(GAINS)),
        **allocation,
    }


def _single_text(c_text, what):
    """`c_text` in single precision (`to_single`), or `CodegenError` saying why not."""
    try:
        return to_single(c_text)
    except SinglePrecisionError as exc:
        raise CodegenError(f"{what}: {exc}") from None


def _expanded(f):
    """`f` as one SX Function where it expands (single precision: one
    generated function with no work vector between stages, measured on the
    Cortex-M4F: 13 % fewer instructions, 168 instead of 712 bytes of stack in
    the API's frame); as it is otherwise. In double the MX Function stays,
    which the CasADi VM runs bit for bit as its C."""
    try:
        return f.expand()
    except RuntimeError:
        return f


def _plugin_inside(f):
    """The name and class of the first Function `f` calls (at any depth)
    that is a plugin interface (an integrator, an NLP solver: CasADi's
    ``*Interface`` classes, which have no generated C), or None."""
    if f.class_name().endswith("Interface"):
        return f"{f.name()!r} ({f.class_name()})"
    if not f.is_a("MXFunction"):
        return None
    for k in range(f.n_instructions()):
        node = f.instruction_MX(k)
        if node.is_call():
            found = _plugin_inside(node.which_function())
            if found:
                return found
    return None


def _vehicle_label(scenario, vehicle):
    """The vehicle a controller is for: every name the scenario gives to a
    vehicle with its numbers (the code is the same for all of them, and is
    shared), and the digest of those numbers."""
    names = sorted({a.model.name for a in scenario.agents if a.model.digest == vehicle.digest} | {vehicle.name})
    return f"{' = '.join(names)} (vehicle digest {vehicle.digest[:12]})"


def fill_template(text, subst):
    """`text` with every ``@KEY@`` of `subst` replaced (a line holding only an
    empty placeholder removed); an unfilled placeholder is an error."""
    for key, value in subst.items():  # a line holding only a placeholder with no text goes
        text = re.sub(rf"(?m)^[ \t]*@{key}@\n", "" if value == "" else f"@{key}@\n", text)
    for key, value in subst.items():
        text = text.replace(f"@{key}@", value)
    left = re.search(r"@[A-Z_]+@", text)
    if left:
        raise RuntimeError(f"unfilled template placeholder {left.group()}")
    return text


#: The unit of each actuator type's command.
_UNITS = {"thruster": "N (thrust)", "propeller": "N (open-water thrust)", "fin": "rad (angle)",
          "channel": "N or N m (generalized force)"}


def _actuator_rows(layer):
    """``(name, type, unit, range text, time constant)`` per actuator: the
    range at rest, or where it depends on the speed (a propeller) that rule."""
    rows = []
    for a in layer.actuators:
        if isinstance(a, Propeller):  # its thrust range moves with the advance speed
            rng = f"[thrust(nu, -{a.rpm_max:g} rpm), thrust(nu, {a.rpm_max:g} rpm)] (depends on the speed)"
        else:
            lo, hi = (float(ca.DM(v)) for v in a.command_range(ca.DM.zeros(6)))
            rng = f"[{lo!r}, {hi!r}]"
        rows.append((a.name, a.kind, _UNITS[a.kind], rng, float(a.time_constant)))
    return rows


def allocation_texts(prefix, layer, alloc):
    """The template pieces of the allocation's API and test bench (empty under ideal actuation)."""
    keys = ("ALLOCATION_H", "ALLOCATION_C", "ALLOCATION_COLUMNS", "ALLOCATION_BENCH", "ALLOCATION_DOC")
    if layer is None:
        return dict.fromkeys(keys, "")
    P, G, m = prefix, prefix.upper(), layer.m
    table = "\n".join(f" *   {k:2d}  {c_comment_text(n)}  {t}, {u}, range {r}, time constant {tc!r} s"
                      for k, (n, t, u, r, tc) in enumerate(_actuator_rows(layer)))
    h = (f"\n/* Allocation (SPEC section 13): the commands of the {m} actuators, in this order:\n{table}\n"
         f" * u = argmin |W (B(nu) u - tau_q)|^2 + eps |u|^2 within their limits at nu. */\n"
         f"#define {G}_N_ACTUATORS {m}\n"
         f"#define {G}_E_NOT_CONVERGED 7 /* allocate: the iteration bound was reached; u is within the limits, "
         f"not the minimizer */\n"
         f"typedef struct {{\n    {P}_real nu[6];    /* own body velocity [m/s, rad/s] */\n"
         f"    {P}_real tau_q[6]; /* the quantized command q(tau) [N, N m] */\n}} {P}_allocation_input;\n\n"
         f"typedef struct {{\n    {P}_real u[{m}];           /* actuator commands, in the order above */\n"
         f"    {P}_real tau_applied[6]; /* B(nu) u: the force the commands give once the actuators reach them "
         f"[N, N m] */\n    {P}_real saturated[{m}];   /* 1 where a command is at a limit, else 0 */\n"
         f"    {P}_real residual;       /* |B(nu) u - tau_q| [N] */\n}} {P}_allocation_output;\n\n"
         f"int {P}_allocate(const {P}_allocation_input* in, {P}_allocation_output* out);\n")
    c = (f"\nint {P}_allocate(const {P}_allocation_input* in, {P}_allocation_output* out) {{\n"
         f"    const casadi_real* arg[{P}_allocation_SZ_ARG];\n    casadi_real* res[{P}_allocation_SZ_RES];\n"
         f"    casadi_int iw[{P}_allocation_SZ_IW + 1];\n    casadi_real w[{P}_allocation_SZ_W + 1];\n"
         f"    {P}_allocation_output tmp;\n    {P}_real converged = 0.0;\n"
         f"    if (in == NULL || out == NULL) {{\n        return {G}_E_NULL;\n    }}\n"
         f"    if (!(all_finite(in->nu, 6) && all_finite(in->tau_q, 6))) {{\n        return {G}_E_NONFINITE_INPUT;\n    }}\n"
         f"    arg[0] = in->nu;\n    arg[1] = in->tau_q;\n    res[0] = tmp.u;\n    res[1] = tmp.tau_applied;\n"
         f"    res[2] = tmp.saturated;\n    res[3] = &tmp.residual;\n    res[4] = &converged;\n"
         f"    if ({P}_allocation(arg, res, iw, w, 0) != 0) {{\n        return {G}_E_EVAL;\n    }}\n"
         f"    *out = tmp;\n"
         f"    if (!(all_finite(tmp.u, {m}) && all_finite(tmp.tau_applied, 6) && isfinite(tmp.residual))) {{\n"
         f"        return {G}_E_NONFINITE_OUTPUT;\n    }}\n"
         f"    return converged == 1.0 ? {G}_OK : {G}_E_NOT_CONVERGED;\n}}\n")
    names = [n for n, *_ in _actuator_rows(layer)]
    columns = ("," + ",".join(f"u_{n}" for n in names) + ",tau_applied_0,tau_applied_1,tau_applied_2,"
               "tau_applied_3,tau_applied_4,tau_applied_5," + ",".join(f"saturated_{n}" for n in names)
               + ",residual,allocation_status")
    bench = (f"        {{ /* the allocation of this row's tau (without the input quantizer) at its nu */\n"
             f"            {P}_allocation_input a;\n            {P}_allocation_output b;\n"
             f"            int s;\n            memcpy(a.nu, x.nu, sizeof a.nu);\n"
             f"            memcpy(a.tau_q, y.tau, sizeof a.tau_q);\n            memset(&b, 0, sizeof b);\n"
             f"            s = {P}_allocate(&a, &b);\n            failures += s != 0;\n"
             f"            write_vec(out, b.u, {m});\n            write_vec(out, b.tau_applied, 6);\n"
             f"            write_vec(out, b.saturated, {m});\n            write_vec(out, &b.residual, 1);\n"
             f"            fprintf(out, \",%d\", s);\n        }}")
    doc = (f" * Each row then also holds the allocation of its tau (without the input quantizer) at its nu:\n"
           f" * u[{m}], tau_applied[6], saturated[{m}], residual and allocation_status ({P}_allocate's);\n"
           f" * a status that is not OK counts as a failing row too.")
    return {"ALLOCATION_DOC": doc, "ALLOCATION_H": h.rstrip("\n"), "ALLOCATION_C": c.rstrip("\n"), "ALLOCATION_COLUMNS": columns, "ALLOCATION_BENCH": bench}


def _actuation_manifest(scenario, prefix, layer, alloc):
    """The manifest's ``actuation``: the model and, under ``vehicle``, the
    allocation's C function, API and I/O, and the actuators in order with
    their units, limits and time constants."""
    if layer is None:
        return {"model": "ideal", "note": "the paper's assumption: the controller's tau is the generalized force, "
                                          "without actuator limits; no allocation is exported"}
    return {"model": "vehicle", "weights": list(layer.weights), "eps": layer.eps,
            "allocation": {"function": f"{prefix}_allocation", "api": f"{prefix}_allocate",
                           "inputs": [{"name": alloc.name_in(k), "size": alloc.size1_in(k)} for k in range(2)],
                           "outputs": [{"name": alloc.name_out(k), "size": alloc.size1_out(k)} for k in range(5)],
                           "instructions": operation_count(alloc)},
            "actuators": [{"name": n, "type": t, "unit": u, "range": r, "time_constant_s": tc}
                          for n, t, u, r, tc in _actuator_rows(layer)]}


def compile_flags(precision, generated=False):
    """The strict flags of the controller's C in `precision`: `C_FLAGS`
    (hand-written) or `GENERATED_C_FLAGS`, and in single precision the
    warnings that catch any double left (`SINGLE_FLAGS`), errors too."""
    flags = GENERATED_C_FLAGS if generated else C_FLAGS
    return flags + (SINGLE_FLAGS if Precision(precision) is Precision.SINGLE else [])


def _stack_doubles(c_text):
    """Number of local scalars the generated function declares (a00, a01, ...)."""
    return len(set(re.findall(r"\ba(\d+)\b", c_text)))


def _manifest(scenario, agent, vehicle, f, operations, prefix, texts, controller=None,
              precision=Precision.DOUBLE):
    def io(table):
        return [{"name": n, "size": s, "unit": u, "meaning": m} for n, s, u, m in table]
    return {
        "function": prefix,
        "api": {"eval": f"{prefix}_eval", "input_struct": f"{prefix}_input",
                "output_struct": f"{prefix}_output", "scenario_gains": f"{prefix}_scenario_gains",
                "status": {"OK": 0, "E_NULL": 1, "E_NONFINITE_INPUT": 2, "E_PITCH": 3, "E_GAINS": 4,
                           "E_EVAL": 5, "E_NONFINITE_OUTPUT": 6}},
        "inputs": io(INPUTS), "outputs": io(OUTPUTS),
        "scenario": {"name": scenario.name, "digest": scenario.digest, "agent": agent + 1,
                     "offset": list(scenario.agents[agent].offset),
                     "gains": dict(zip(GAINS,
                                       [float(g) for g in scenario.gains_vector()]))},
        "vehicle": {"name": vehicle.name, "digest": vehicle.digest, "mass": vehicle.mass,
                    "names": sorted({a.model.name for a in scenario.agents if a.model.digest == vehicle.digest}
                                    | {vehicle.name}),
                    "M_diag": np.diag(vehicle.M).tolist()},
        "casadi_version": ca.__version__, "auvsym_version": auvsym.__version__,
        "instructions": operations, "work": {"sz_arg": int(f.sz_arg()), "sz_res": int(f.sz_res()),
                                                          "sz_iw": int(f.sz_iw()), "sz_w": int(f.sz_w())},
        # no path: the files are the same wherever the controller file was
        "controller": {"source": "paper"} if controller is None else {
            "source": "file", "sha256": controller.sha256, "function": controller.function.name()},
        "tau_solver": {"method": "Halley steps from a clipped asymptotic or cubic guess",
                       "iterations": SOLVE_ITERATIONS, "relative_residual_max": 1e-12}
        if controller is None else {"method": "the user's controller's own"},
        "precision": {"real": precision.c_type, "name": precision.value,
                      "note": "bit for bit the CasADi virtual machine" if precision is Precision.DOUBLE else
                      "float arithmetic throughout; <prefix>_in_double.c calls it from a double host"},
        "compile_flags": {"generated": compile_flags(precision, True), "hand_written": compile_flags(precision)},
        "files": {name: hashlib.sha256(text.encode()).hexdigest() for name, text in sorted(texts.items())},
    }


def compile_shared(gen, check=True, cached=False, cache=True, api=True):
    """Build ``<prefix>.so`` from the generated C and the API with the system
    compiler (strict flags, warnings are errors) and check that
    ``casadi.external`` loads it and agrees with the CasADi Function.

    The library is cached by the SHA-256 of its sources, flags and compiler
    (`auvsym.toolchain.cached_library`): the same controller is compiled
    once per machine and cache, whoever asks for it.

    Parameters
    ----------
    cached : bool
        Return the library's path in the cache (content-addressed: the same
        in every process and for every output directory, so that code linked
        against it is cached too) instead of its copy in ``gen.out_dir``.
    cache : bool
        Use the cache at all (False: always compile, e.g. to time it).
    api : bool
        Link the API (``<prefix>_api.c``) in. Without it the library,
        ``<prefix>_core.so``, holds the generated controller function alone:
        the same for every tuning (the API carries the scenario's gains,
        ``<prefix>_scenario_gains``), which is what a simulation links its
        compiled chunks against, so that a sweep over delta or a gain loads
        them from the cache too.

    Returns
    -------
    pathlib.Path
        The shared library.

    Raises
    ------
    CompilerError
    """
    so = gen.out_dir / (f"{gen.prefix}.so" if api else f"{gen.prefix}_core.so")
    sources = ((gen.files["c"], compile_flags(gen.precision, True)),
               *([(gen.files["api_c"], compile_flags(gen.precision))] if api else []),
               *([(gen.files["in_double"], compile_flags(gen.precision))] if "in_double" in gen.files else []))
    headers = (gen.files["h"], *([gen.files["api_h"]] if api else []))
    key = "\0".join([*(f"{' '.join(flags)}\0{src.read_text()}" for src, flags in sources),
                     *(h.read_text() for h in headers), find_compiler()])

    def build(target):
        objs = []
        for src, flags in sources:
            obj = target.parent / (src.stem + ".o")
            run_compiler([*flags, "-fPIC", "-c", str(src), "-o", str(obj)])
            objs.append(str(obj))
        run_compiler(["-shared", *objs, "-o", str(target), "-lm"])

    library = cached_library(so.name, key, build, cache)
    atomic_write(so, library.read_bytes())  # a unique temporary next to `so`, then renamed
    if cached:
        so = library
    if check:
        ext = ca.external(double_entry(gen, gen.prefix), str(so))
        rng = np.random.default_rng(0)
        args = [rng.normal(size=ext.size1_in(k)) for k in range(ext.n_in())]
        args[0][4] = 0.3  # a valid pitch
        args[7] = np.abs(args[7]) + 0.1
        args[7][GAIN["delta"]] = 0.2
        # a load check (the library is this controller); float's own error is measured by
        # auvsym.verification.float32 over the operating envelope, not assumed here
        rel = 1e-12 if gen.precision is Precision.DOUBLE else 1e-4
        for a, b in zip(ext(*args), gen.function(*args)):
            if np.abs(np.array(a) - np.array(b)).max() > rel * (1 + np.abs(np.array(b)).max()):
                raise CompilerError(f"{so}: casadi.external disagrees with the CasADi Function")
    return so


def double_entry(gen, name):
    """The symbol through which a double host (``casadi.external``) calls the
    generated function `name` of `gen`: `name` itself in double, its
    ``_in_double`` adapter in single precision."""
    return name if gen.precision is Precision.DOUBLE else f"{name}_in_double"
