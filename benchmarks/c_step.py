"""The exported C controller's size and cost per step (docs/firmware.md).

    python benchmarks/c_step.py                                   # the actuated study's config
    python benchmarks/c_step.py experiments/tune_paper.toml --double

Exports the config's controller (``ara-jax export-c``), compiles it with gcc (``-std=c99 -O2``,
and ``-Os``), reports ``size`` of the object (x86-64), the operation counts of one step, and the
time of one ``ara_step`` call on this CPU: 10,000 samples of a closed-loop-like input sequence
(precomputed, so that nothing but the step is timed), repeated 200 times, the best of 5 runs.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import cpu_model  # noqa: E402

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include "ara_controller.h"
#include <math.h>
#include <stdio.h>
#include <time.h>
#define N 10000
static ara_inputs inputs[N];
int main(void)
{
    ara_state st;
    ara_outputs out;
    double best = 1e30, sink = 0.0;
    for (int k = 0; k < N; k++) {
        double t = 1e-3 * k;
        inputs[k].q[0] = (REAL)(0.2 * sin(t) + 0.01 * cos(7.0 * t));
        inputs[k].q[1] = (REAL)(0.3 * cos(t) - 0.01 * sin(5.0 * t));
        inputs[k].dq[0] = (REAL)(0.2 * cos(t));
        inputs[k].dq[1] = (REAL)(-0.3 * sin(t));
        inputs[k].q_d[0] = (REAL)(0.2 * sin(t));
        inputs[k].q_d[1] = (REAL)(0.3 * cos(t));
        inputs[k].dq_d[0] = (REAL)(0.2 * cos(t));
        inputs[k].dq_d[1] = (REAL)(-0.3 * sin(t));
        inputs[k].ddq_d[0] = (REAL)(-0.2 * sin(t));
        inputs[k].ddq_d[1] = (REAL)(-0.3 * cos(t));
    }
    for (int run = 0; run < 5; run++) {
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (int rep = 0; rep < 200; rep++) {
            ara_init(&st);
            for (int k = 0; k < N; k++) {
                ara_step(&st, &inputs[k], (REAL)1e-3, &out);
                sink += out.tau[0];
            }
        }
        clock_gettime(CLOCK_MONOTONIC, &b);
        double ns = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / (200.0 * N);
        if (ns < best) best = ns;
    }
    printf("%.1f %g\n", best, sink);
    return 0;
}
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "experiments" / "tune_actuated.toml"))
    ap.add_argument("--double", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        cmd = [sys.executable, "-m", "ara_jax", "export-c", args.config, "--out", str(d / "c")]
        said = subprocess.run(cmd + (["--double"] if args.double else []), capture_output=True,
                              text=True, check=True).stderr.strip().splitlines()  # fmt: skip
        print(said[-1])
        real = "double" if args.double else "float"
        (d / "c" / "bench.c").write_text(HARNESS.replace("REAL", real))
        for opt in ("-O2", "-Os"):
            obj = d / f"a{opt}.o"
            subprocess.run(["gcc", "-std=c99", opt, "-c", str(d / "c" / "ara_controller.c"),
                            "-o", str(obj)], check=True)  # fmt: skip
            size = subprocess.run(["size", str(obj)], capture_output=True, text=True).stdout
            print(f"{opt}: size (text data bss dec): {' '.join(size.splitlines()[1].split()[:4])}")
        exe = d / "bench"
        src = [str(d / "c" / "bench.c"), str(d / "c" / "ara_controller.c")]
        subprocess.run(["gcc", "-std=c99", "-O2", "-I", str(d / "c"), *src, "-o", str(exe), "-lm"],
                       check=True)  # fmt: skip
        ns = float(subprocess.run([str(exe)], capture_output=True, text=True).stdout.split()[0])
        print(f"ara_step: {ns:.1f} ns a call ({real}, gcc -O2, {cpu_model()})")


if __name__ == "__main__":
    main()
