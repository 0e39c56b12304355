"""The controller on the emulated Cortex-M4F, single against double, in one run.

    python -m benchmarks.embedded [--rows N] [--out FILE]

For ``paper-admissible`` (the paper's law) and ``bluerov2-formation`` (the
law and the allocation for 8 thrusters), each in single and in double
precision: `auvsym.app.codegen` with ``target="cortex-m4f"`` builds the bare-
metal bench with arm-none-eabi-gcc and runs it on QEMU's mps2-an386 under
``-icount shift=0`` (instructions, not cycles: `auvsym.codegen.target`).
Reported per build: instructions per call (mean, min, max over the rows),
the worst-case stack of one call, the stack a call used, text of the
controller's objects, and the ulps against the x86 build. Beside them the
x86 figure of the same run: ns per call of the double controller in a C
loop (``bench_controller.c``, the generated code's flags), median of 5.

Then the closed loop with the float C in it against double
(`auvsym.app.compare_precision`), 60 s of each scenario: how far the
trajectories part, the formation error of each, and the fraction of saved
quantized commands that differ.

The issue's bars: single, the law alone <= 6 000 instructions; with the
allocation for 8 thrusters <= 30 000; stack <= 1 KiB and text <= 16 KiB for
the law.
"""

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from auvsym import app
from auvsym.toolchain import GENERATED_C_FLAGS, run_compiler
from benchmarks import emit

HERE = Path(__file__).parent


def m4f(scenario, precision, rows, work):
    res = app.codegen(scenario, out=work / f"{scenario}-{precision}", precision=precision, target="cortex-m4f",
                      bench_rows=rows)
    t = res.target
    q = t["qemu"]
    row = {"instructions": q["eval"], "function_instructions": q["function"], "stack_worst_bytes": t["stack"]["auvsym_controller_eval"]["bytes"],
           "stack_path": t["stack"]["auvsym_controller_eval"]["path"], "stack_used_bytes": q["stack_used_bytes"],
           "text_controller_bytes": t["size"]["controller_objects"]["text"],
           "image": t["size"]["controller_image"], "heap_symbols": t["heap"]["forbidden_found"]}
    if "allocate" in q:
        row["allocation_instructions"] = q["allocate"]
        row["allocation_stack_worst_bytes"] = t["stack"]["auvsym_controller_allocate"]["bytes"]
        row["law_and_allocation_instructions_max"] = q["eval"]["instructions_max"] + q["allocate"]["instructions_max"]
    if "ulp_vs_x86" in q:
        row["ulp_vs_x86"] = q["ulp_vs_x86"]
    return row, res.generated


def x86_ns(gen, work):
    exe = work / "bench_controller"
    run_compiler([*GENERATED_C_FLAGS, f"-I{gen.out_dir}", str(HERE / "bench_controller.c"), str(gen.files["api_c"]),
                  str(gen.files["c"]), "-o", str(exe), "-lm"])
    out = subprocess.run([str(exe), "200000", "5", "varied"], capture_output=True, text=True, check=True).stdout
    ns = [float(ln.split()[0]) for ln in out.splitlines() if ln.strip() and ln.split()[0][0].isdigit()][:5]
    return {"median_ns": statistics.median(ns), "runs_ns": ns}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=64)
    p.add_argument("--out")
    args = p.parse_args(argv)
    result = {"rows": args.rows}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for scenario in ("paper-admissible", "bluerov2-formation"):
            for precision in ("single", "double"):
                print(f"{scenario} {precision} on QEMU ...", file=sys.stderr, flush=True)
                row, gen = m4f(scenario, precision, args.rows, work)
                if precision == "double" and scenario == "paper-admissible":
                    row["x86_double_ns_per_call"] = x86_ns(gen, work)
                result[f"{scenario}/{precision}"] = row
    for scenario in ("paper-admissible", "bluerov2-formation"):
        print(f"{scenario}: the closed loop in single against double ...", file=sys.stderr, flush=True)
        result[f"{scenario}/closed_loop"] = app.compare_precision(scenario)
    s, d = result["paper-admissible/single"], result["paper-admissible/double"]
    result["ratios"] = {
        "double_over_single_instructions": d["instructions"]["instructions_mean"] / s["instructions"]["instructions_mean"],
        "double_over_single_text": d["text_controller_bytes"] / s["text_controller_bytes"]}
    brov = result["bluerov2-formation/single"]
    result["bars"] = {
        "law_single_max_instructions<=6000": s["instructions"]["instructions_max"] <= 6000,
        "law_single_mean_instructions<=6000": s["instructions"]["instructions_mean"] <= 6000,
        "function_single_max_instructions<=6000": s["function_instructions"]["instructions_max"] <= 6000,
        "function_single_mean_instructions<=6000": s["function_instructions"]["instructions_mean"] <= 6000,
        "law_and_allocation_max<=30000": brov["law_and_allocation_instructions_max"] <= 30000,
        "stack_worst<=1024": s["stack_worst_bytes"] <= 1024, "text<=16384": s["text_controller_bytes"] <= 16384}
    emit(result, args.out)


if __name__ == "__main__":
    main()
