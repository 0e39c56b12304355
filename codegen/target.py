"""The controller on its target: a Cortex-M4F build, its size, stack and heap,
and a run on QEMU's Cortex-M4 board with its instructions counted.

`write_target` adds the bare-metal files to a generated controller's
directory (``m4f_*``: start-up code with the vector table, the link script
of QEMU's ``mps2-an386``, a bench and an image of the controller alone, the
bench's inputs, and ``m4f.mk``). `build_target` compiles them with
``arm-none-eabi-gcc`` at the strict flags of the precision and measures:

* the size of the controller's own objects and of its image
  (``arm-none-eabi-size``);
* the worst-case stack of one controller call: the call graph of the
  linked image read from its disassembly (every ``bl``/``b.w`` to a symbol),
  each function's frame from its prologue (``push``, ``vpush``, ``sub sp``),
  the deepest path from ``<prefix>_eval``; gcc's ``-fstack-usage`` for the
  functions compiled here is the cross-check (the libraries' functions have
  none, hence the disassembly);
* that no heap is linked: the symbols of the controller's own image.

`run_target` runs the bench under ``qemu-system-arm -icount shift=0`` (one
instruction per virtual nanosecond): SysTick, on the processor clock of
25 MHz, then ticks once every 40 instructions. The bench calibrates that
with a loop of a known instruction count and reads SysTick around each
call; the count is of instructions, not cycles (QEMU models no pipeline,
wait states or FPU latencies). It compares the outputs with the x86 build
of the same C and precision (the test bench on the same rows), in units in
the last place.
"""

import dataclasses
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

import auvsym
from auvsym.files import atomic_write, json_text
from auvsym.toolchain import CompilerError, run_compiler

from .precision import Precision

__all__ = ["TARGETS", "ARCH_FLAGS", "TargetError", "write_target", "build_target", "run_target",
           "target_tools", "QEMU_COMMAND", "FORBIDDEN", "ulp_distance"]

#: The targets `codegen --target` knows.
TARGETS = ("cortex-m4f",)
#: The Cortex-M4F with its single-precision FPU, hard-float calling convention.
ARCH_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
_LINK_FLAGS = ["-T", "m4f_link.ld", "-nostartfiles", "--specs=nano.specs", "-Wl,--gc-sections"]
#: QEMU's Cortex-M4 board, instructions counted, semihosting for the output.
QEMU_COMMAND = ["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none",
                "-icount", "shift=0", "-semihosting-config", "enable=on,target=native", "-kernel"]
#: Symbols that would mean a heap or stdio in the controller's image.
FORBIDDEN = ("malloc", "free", "calloc", "realloc", "_malloc_r", "_free_r", "_sbrk", "_sbrk_r", "printf",
             "_printf_r", "puts", "fputs", "_write", "_write_r")
_TOOLS = {"arm-none-eabi-gcc": "gcc-arm-none-eabi", "arm-none-eabi-size": "binutils-arm-none-eabi",
          "arm-none-eabi-nm": "binutils-arm-none-eabi", "arm-none-eabi-objdump": "binutils-arm-none-eabi",
          "qemu-system-arm": "qemu-system-arm"}
_TEMPLATES = Path(__file__).parent / "templates" / "m4f"
_RUN_TIMEOUT_S = 300


class TargetError(CompilerError):
    """A target's toolchain is missing, or building or running on it failed."""


def target_tools(run=True):
    """The cross tools' paths; `TargetError` naming the Debian package of the first one missing."""
    need = [t for t in _TOOLS if run or t != "qemu-system-arm"]
    found = {t: shutil.which(t) for t in need}
    missing = [t for t in need if not found[t]]
    if missing:
        pkgs = sorted({_TOOLS[t] for t in missing} | ({"libnewlib-arm-none-eabi"} if "arm-none-eabi-gcc" in missing
                                                     else set()))
        raise TargetError(f"the Cortex-M4F target needs {', '.join(missing)} (Debian: apt-get install "
                          f"{' '.join(pkgs)})")
    return found


def _cflags(precision):
    from .generate import compile_flags
    return [*compile_flags(precision), *ARCH_FLAGS, "-ffunction-sections", "-fdata-sections", "-fstack-usage"]


def write_target(gen, rows, fill):
    """Write the ``m4f_*`` files of `gen` (a `GeneratedController`): `rows`
    (k, 45) are the bench's controller inputs (rounded to float, the same in
    ``m4f_bench_inputs.h`` as bit patterns and in ``m4f_inputs.csv`` as text
    that reads back to them); `fill` the generator's template filler.

    Returns ``{name: path}``."""
    rows = np.asarray(rows, dtype=np.float32)
    if rows.ndim != 2 or rows.shape[1] != 45 or not np.isfinite(rows).all():
        raise ValueError(f"bench rows must be finite, (k, 45): got {rows.shape}")
    G = gen.prefix.upper()
    subst = {"PREFIX": gen.prefix, "GUARD": G, "AUVSYM_VERSION": auvsym.__version__,
             "PRECISION": gen.precision.value, "M4F_ARCH": " ".join(ARCH_FLAGS),
             "M4F_CFLAGS": " ".join(_cflags(gen.precision)) + " -I.",
             "M4F_LDFLAGS": " ".join(ARCH_FLAGS + _LINK_FLAGS), "QEMU_COMMAND": " ".join(QEMU_COMMAND)}
    texts = {f"m4f_{t}": fill((_TEMPLATES / t).read_text(), subst)
             for t in ("startup.c", "bench.c", "heapcheck.c")}
    texts["m4f_link.ld"] = (_TEMPLATES / "link.ld").read_text()
    texts["m4f.mk"] = fill((_TEMPLATES / "m4f.mk").read_text(), subst)
    bits = rows.view(np.uint32)
    body = ",\n".join("    {" + ", ".join(f"0x{b:08x}u" for b in r) + "}" for r in bits)
    texts["m4f_bench_inputs.h"] = (f"/* m4f_bench_inputs.h -- {len(rows)} controller inputs of the bench (45 floats "
                                   f"each, SPEC section 6 order, as bit patterns); m4f_inputs.csv holds the same. "
                                   f"Generated by auvsym {auvsym.__version__}. */\n#include <stdint.h>\n"
                                   f"#define BENCH_ROWS {len(rows)}u\n"
                                   f"static const uint32_t bench_inputs[BENCH_ROWS][45] = {{\n{body}\n}};\n")
    texts["m4f_inputs.csv"] = "".join(",".join(np.format_float_positional(v, unique=True) for v in r) + "\n"
                                      for r in rows)
    return {name: atomic_write(gen.out_dir / name, text) for name, text in texts.items()}


@dataclasses.dataclass(frozen=True)
class TargetBuild:
    """What `build_target` built and measured."""

    elf: Path  #: the bench image (in a private directory)
    work: Path  #: that directory
    size: dict  #: text/data/bss of the controller's objects and of its image
    stack: dict  #: worst-case stack of one call, per entry, with the deepest path
    heap: dict  #: symbols of the controller's image that mean a heap or stdio (none expected)
    flags: list

    def to_json(self):
        return {"size": self.size, "stack": self.stack, "heap": self.heap, "flags": self.flags}


def _run(cmd, cwd):
    try:
        res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    except OSError as exc:
        raise TargetError(f"cannot run {cmd[0]}: {exc}") from None
    if res.returncode != 0:
        raise TargetError(f"{' '.join(cmd)} failed:\n{res.stderr.strip()[-2000:]}")
    return res.stdout


def _size(tools, files, cwd):
    out = _run([tools["arm-none-eabi-size"], "-B", "-t", *files], cwd)
    total = out.strip().splitlines()[-1].split()
    return {"text": int(total[0]), "data": int(total[1]), "bss": int(total[2])}


def build_target(gen):
    """Compile and link the ``m4f_*`` files of `gen` in a private directory
    and measure them (module docstring). Raises `TargetError`."""
    tools = target_tools(run=False)
    work = Path(tempfile.mkdtemp(prefix="auvsym-m4f-"))
    names = [gen.files["c"].name, gen.files["h"].name, gen.files["api_c"].name, gen.files["api_h"].name,
             "m4f_startup.c", "m4f_bench.c", "m4f_heapcheck.c", "m4f_link.ld", "m4f_bench_inputs.h"]
    for n in names:
        shutil.copyfile(gen.out_dir / n, work / n)
    cc, flags = tools["arm-none-eabi-gcc"], _cflags(gen.precision)
    objects = {}
    for src in (gen.files["c"].name, gen.files["api_c"].name, "m4f_startup.c", "m4f_bench.c", "m4f_heapcheck.c"):
        extra = ["-Wno-unused-parameter"] if src == gen.files["c"].name else []
        obj = src[:-2] + ".o"
        _run([cc, *flags, *extra, "-I.", "-c", src, "-o", obj], work)
        objects[src] = obj
    own = [objects[gen.files["c"].name], objects[gen.files["api_c"].name]]
    link = [cc, *ARCH_FLAGS, *_LINK_FLAGS]
    _run([*link, objects["m4f_bench.c"], objects["m4f_startup.c"], *own, "-lm", "-o", "m4f_bench.elf"], work)
    _run([*link, objects["m4f_heapcheck.c"], objects["m4f_startup.c"], *own, "-lm", "-o", "m4f_heapcheck.elf"],
         work)
    size = {"controller_objects": _size(tools, own, work), "controller_image": _size(tools, ["m4f_heapcheck.elf"],
                                                                                     work),
            "note": "controller_objects: the generated C and its API alone; controller_image: with the start-up "
                    "code and every library function it calls (libm's float functions, memset, memcpy)"}
    symbols = set(_run([tools["arm-none-eabi-nm"], "m4f_heapcheck.elf"], work).split()[2::3])
    symbols |= {ln.split()[-1] for ln in _run([tools["arm-none-eabi-nm"], "m4f_heapcheck.elf"], work).splitlines()
                if ln.split()}
    heap = {"forbidden_found": sorted(s for s in FORBIDDEN if s in symbols),
            "checked": list(FORBIDDEN), "image": "m4f_heapcheck.elf (the controller alone, --gc-sections)"}
    disassembly = _run([tools["arm-none-eabi-objdump"], "-d", "--no-show-raw-insn", "m4f_heapcheck.elf"], work)
    graph = call_graph(disassembly)
    su = stack_usage_files(work)
    stack = {}
    entries = [f"{gen.prefix}_eval"] + ([f"{gen.prefix}_allocate"] if gen.allocation is not None else [])
    for entry in entries:
        depth, path, unknown = deepest(graph, entry)
        stack[entry] = {"bytes": depth, "path": path, "unbounded": unknown,
                        "frames": {f: graph[f][0] for f in path if f in graph}}
    stack["method"] = ("the disassembly of m4f_heapcheck.elf: each function's frame from its prologue (push, vpush, "
                       "sub sp), the deepest bl/b.w path; -fstack-usage of the functions compiled here agrees "
                       "(gcc_stack_usage)")
    stack["gcc_stack_usage"] = {k: v for k, v in su.items() if k in graph}
    return TargetBuild(elf=work / "m4f_bench.elf", work=work, size=size, stack=stack, heap=heap, flags=flags)


_FUNC = re.compile(r"^([0-9a-f]+) <([^>]+)>:$")
_CALL = re.compile(r"\b(?:bl|b\.w|b|blx)(?:\.w)?\s+[0-9a-f]+ <([^>+]+)(?:\+0x[0-9a-f]+)?>")
_PUSH = re.compile(r"\b(?:push|stmdb\s+sp!,)\s*\{([^}]*)\}")
_VPUSH = re.compile(r"\bvpush\s*\{([^}]*)\}")
_SUBSP = re.compile(r"\bsub(?:\.w|w)?\s+sp,\s*(?:sp,\s*)?#(\d+)")
_STRSP = re.compile(r"\bstr(?:\.w)?\s+\w+,\s*\[sp,\s*#-(\d+)\]!")


def _registers(text):
    n = 0
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            n += int(b.strip()[1:]) - int(a.strip()[1:]) + 1
        elif part:
            n += 1
    return n


def call_graph(disassembly):
    """``{function: (frame bytes, callees, indirect)}`` from ``objdump -d``
    of a Thumb-2 image: the frame is what the prologue pushes and
    subtracts from sp; callees the symbols of its ``bl``/``b.w`` (a branch
    inside the function is not a call); indirect whether it has a ``blx``
    to a register (a call the graph cannot follow)."""
    graph, name, frame, callees, indirect = {}, None, 0, set(), False

    def close():
        if name is not None:
            graph[name] = (frame, callees, indirect)

    for line in disassembly.splitlines():
        m = _FUNC.match(line.strip())
        if m:
            close()
            name, frame, callees, indirect = m.group(2), 0, set(), False
            continue
        if name is None or ":" not in line:
            continue
        code = line.split(":", 1)[1]
        if (p := _PUSH.search(code)):
            frame += 4 * _registers(p.group(1))
        if (p := _VPUSH.search(code)):
            regs = p.group(1)
            frame += (8 if "d" in regs else 4) * _registers(regs)
        if (p := _SUBSP.search(code)):
            frame += int(p.group(1))
        if (p := _STRSP.search(code)):
            frame += int(p.group(1))
        if (c := _CALL.search(code)) and c.group(1) != name:
            callees.add(c.group(1))
        if re.search(r"\bblx\s+r\d+", code):
            indirect = True
    close()
    return graph


def deepest(graph, entry):
    """``(bytes, path, unbounded)``: the deepest stack from `entry` in
    `graph` (`call_graph`); unbounded names the functions on a cycle or
    with an indirect call (their depth is then a lower bound)."""
    unknown, memo = set(), {}

    def walk(f, stack):
        if f in stack:
            unknown.add(f)
            return 0, [f]
        if f in memo:
            return memo[f]
        frame, callees, indirect = graph.get(f, (0, set(), False))
        if f not in graph:
            unknown.add(f)
        if indirect:
            unknown.add(f)
        best, best_path = 0, []
        for c in sorted(callees):
            if c not in graph and not c.startswith("$"):
                continue  # a local label, not a function
            d, p = walk(c, stack | {f})
            if d > best:
                best, best_path = d, p
        memo[f] = (frame + best, [f] + best_path)
        return memo[f]

    depth, path = walk(entry, frozenset())
    return depth, path, sorted(unknown)


def stack_usage_files(work):
    """``{function: bytes}`` from gcc's ``.su`` files in `work` (static and bounded frames)."""
    out = {}
    for su in Path(work).glob("*.su"):
        for line in su.read_text().splitlines():
            parts = line.split("\t")
            if len(parts) >= 3:
                out[parts[0].rsplit(":", 1)[-1]] = int(parts[1])
    return out


def ulp_distance(a, b, scale=None):
    """Units in the last place between float32 arrays `a` and `b`: of the
    larger magnitude of the two, or where `scale` (broadcast) is given, of
    at least that magnitude (so that two values near 0 on a channel whose
    values reach `scale` are not counted in ulps of a tiny number)."""
    a, b = np.asarray(a, dtype=np.float32), np.asarray(b, dtype=np.float32)
    m = np.maximum(np.abs(a), np.abs(b)).astype(np.float32)
    if scale is not None:
        m = np.maximum(m, np.asarray(scale, dtype=np.float32))
    return np.abs(a.astype(np.float64) - b.astype(np.float64)) / np.spacing(m).astype(np.float64)


#: Where the two builds may differ (single precision, ulps of the channel's
#: largest magnitude): alpha and e_v (kinematics, no solve), and tau where
#: float resolves every e_v,k (|e_v,k| >= 2^-20 |nu|). Elsewhere tau may
#: differ by up to ``2 delta / (1 - delta)`` of itself: the sign of ``tanh(e_v
#: tau / epsilon)`` in eq. (49) then rests on the last bit of e_v, which
#: newlib's and glibc's sinf/cosf round differently.
ULP_BOUND = 256


def _parse_bench(text):
    """The bench's lines (`bench.c`'s header): ``(calibration, eval rows,
    allocation rows, function rows, stack)``; a row is ``(status, ticks,
    bit patterns)``."""
    calib, rows, alloc, raw, stack = [], [], [], [], {}
    for line in text.splitlines():
        f = line.split()
        if not f:
            continue
        if f[0] == "C":
            calib.append((int(f[1]), int(f[2])))
        elif f[0] in ("R", "A", "F"):
            {"R": rows, "A": alloc, "F": raw}[f[0]].append((int(f[2]), int(f[3]), [int(x, 16) for x in f[4:]]))
        elif f[0] in ("S", "SA"):
            stack[f[0]] = int(f[1])
    return calib, rows, alloc, raw, stack


def run_target(gen, build, testbench_rows=None, inputs=None):
    """Run the bench of `build` on QEMU and compare it with the x86 build
    (`testbench_rows`, its outputs on the bench's `inputs`, (k, 45)).

    Returns a dict: per call the instruction counts (mean, max, per row),
    the calibration, the stack painted and used, and the largest ulp
    distance of each output from the x86 build of the same C."""
    tools = target_tools()
    try:
        res = subprocess.run([tools["qemu-system-arm"], *QEMU_COMMAND[1:], str(build.elf)], capture_output=True,
                             text=True, stdin=subprocess.DEVNULL, timeout=_RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise TargetError(f"the bench on QEMU did not finish within {_RUN_TIMEOUT_S} s") from None
    text = res.stdout + res.stderr
    if res.returncode != 0:
        raise TargetError(f"the bench on QEMU failed (exit {res.returncode}): {text.strip()[-1000:]}")
    calib, rows, alloc, raw, stack = _parse_bench(text)
    if len(calib) < 2 or not rows:
        raise TargetError(f"the bench on QEMU printed no result: {text.strip()[-500:]}")
    # ticks = a + b * instructions: the loop of n iterations is 2 n instructions
    (n1, t1), (n2, t2) = calib[0], calib[-1]
    per_tick = 2 * (n2 - n1) / (t2 - t1)
    out = {"board": "QEMU mps2-an386 (Cortex-M4), -icount shift=0", "instructions_per_tick": per_tick,
           "calibration": [{"loop_instructions": 2 * n, "ticks": t} for n, t in calib],
           "method": "SysTick (processor clock) read before and after each call, under -icount shift=0; the tick's "
                     "worth in instructions from a loop of known count; resolution one tick",
           "eval": _counts(rows, per_tick), "stack_used_bytes": stack.get("S"),
           "function": dict(_counts(raw, per_tick), note="the generated function alone, without the API's input "
                                                         "and output checks (eval), on the same inputs"),
           "statuses": sorted({s for s, _, _ in rows})}
    if alloc:
        out["allocate"] = _counts(alloc, per_tick)
        out["allocate"]["stack_used_bytes"] = stack.get("SA")
    if gen.precision is Precision.SINGLE and testbench_rows is not None:
        target = np.array([r[2] for r in rows], dtype=np.uint32).view(np.float32)
        host = np.asarray(testbench_rows, dtype=np.float32)
        own = ulp_distance(target, host)
        scaled = ulp_distance(target, host, np.abs(host).max(axis=0))
        names = ("tau", "e_v", "alpha")
        out["ulp_vs_x86"] = {
            "elementwise": {n: float(own[:, 6 * k:6 * k + 6].max()) for k, n in enumerate(names)},
            "at_channel_scale": {n: float(scaled[:, 6 * k:6 * k + 6].max()) for k, n in enumerate(names)},
            "rows_bit_equal": int((own.max(axis=1) == 0).sum()), "rows": len(rows), "bound": ULP_BOUND,
            "note": "elementwise: ulps of the larger of the two values; at_channel_scale: ulps of the channel's "
                    "largest magnitude over the rows (an output near 0 on a channel of large values)"}
        if inputs is not None:
            inputs = np.asarray(inputs, dtype=np.float32)
            e_v, nu = host[:, 6:12], inputs[:, 6:12]
            resolved = (np.abs(e_v) >= 2.0 ** -20 * np.abs(nu).max(axis=1, keepdims=True)).all(axis=1)
            delta = inputs[:, 43].astype(float)
            jump = np.abs(target[:, :6].astype(float) - host[:, :6]) / np.maximum(np.abs(host[:, :6]), 1e-30)
            out["ulp_vs_x86"]["tau_resolved_rows"] = int(resolved.sum())
            out["ulp_vs_x86"]["tau_at_channel_scale_resolved"] = float(scaled[resolved, :6].max(initial=0.0))
            out["ulp_vs_x86"]["tau_relative_unresolved"] = float(jump[~resolved].max(initial=0.0))
            out["ulp_vs_x86"]["tau_relative_allowed_unresolved"] = float((2 * delta / (1 - delta)).max())
    return out


def _counts(rows, per_tick):
    ins = np.array([t for _, t, _ in rows], dtype=float) * per_tick
    return {"instructions_mean": float(ins.mean()), "instructions_max": float(ins.max()),
            "instructions_min": float(ins.min()), "calls": len(rows)}


def x86_testbench(gen, work):
    """Build the x86 test bench of `gen` (same C, same precision) in `work`
    and run it on ``m4f_inputs.csv``: (rows, 18) of its outputs."""
    from .generate import compile_flags
    tb = Path(work) / "x86_testbench"
    srcs = [str(gen.files["c"]), str(gen.files["api_c"]), str(gen.files["testbench"])]
    run_compiler([*compile_flags(gen.precision), "-Wno-unused-parameter", "-I", str(gen.out_dir), *srcs, "-o",
                  str(tb), "-lm"])
    res = subprocess.run([str(tb), str(gen.out_dir / "m4f_inputs.csv")], capture_output=True, text=True,
                         stdin=subprocess.DEVNULL)
    if res.returncode not in (0, 1):
        raise TargetError(f"the x86 test bench failed: {res.stderr.strip()[-500:]}")
    lines = res.stdout.strip().splitlines()[1:]
    return np.array([[float(x) for x in ln.split(",")[1:19]] for ln in lines])


def manifest_with_target(gen, build, run):
    """`gen`'s manifest with a ``target`` block; rewritten last (atomically)."""
    manifest = dict(gen.manifest)
    manifest["target"] = {"name": "cortex-m4f", "compiler": find_compiler_version(), **build.to_json(),
                          **({"qemu": run} if run is not None else {"qemu": None})}
    atomic_write(gen.files["manifest"], json_text(manifest, sort_keys=True))
    return manifest


def find_compiler_version():
    try:
        return subprocess.run(["arm-none-eabi-gcc", "--version"], capture_output=True, text=True,
                              stdin=subprocess.DEVNULL).stdout.splitlines()[0]
    except (OSError, IndexError):
        return None


