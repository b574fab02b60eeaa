"""The benchmark's agreement check at float64 beside float32 (docs/benchmarks.md):

    python benchmarks/agreement.py

64 scenarios of case 7.2, 0.6 s: ara-jax's sweep against the batch-last NumPy loop in float64
and at ara-jax's default precision against NumPy in float32, and Numba's float32 loop against
NumPy in float64 (largest relative difference of rms_error).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))

import os  # noqa: E402

from ara_jax.app._xla import configure_process  # noqa: E402

configure_process(os.environ)  # as `ara-jax sweep` and `make bench` run it
import jax  # noqa: E402
import numba_loop  # noqa: E402
import numpy as np  # noqa: E402
import numpy_batch_last  # noqa: E402

from ara_jax.app.sweep import run_sweep  # noqa: E402
from ara_jax.config.schema import resolve  # noqa: E402
from ara_jax.config.sweep import parse_sweep  # noqa: E402

jax.config.update("jax_enable_x64", True)  # a program of its own: float64 as the command runs

B, T = 64, 0.6


def main() -> None:
    for prec, dtype in (("float64", np.float64), ("compensated", np.float32)):
        raw = {
            "sim": {"t_final": T, "save_dt": T, "settle_time": 0.0, "precision": prec},
            "sweep": {
                "mode": "grid",
                "axes": {"plant.payload_mass": {"start": 0.0, "stop": 2.0, "num": B}},
            },
        }
        cfg = resolve(raw)
        ours = run_sweep(cfg, parse_sweep(raw, cfg), None, progress=False).metrics["rms_error"]
        ref, _ = numpy_batch_last.simulate(B, T, dtype=dtype)
        print(f"ara-jax {prec} vs NumPy {dtype.__name__}: {np.max(np.abs(ours / ref - 1)):.2g}")
    nb, _ = numba_loop.simulate(B, T, threads=1)
    ref64, _ = numpy_batch_last.simulate(B, T, dtype=np.float64)
    print(f"Numba float32 vs NumPy float64: {np.max(np.abs(nb / ref64 - 1)):.2g}")


if __name__ == "__main__":
    main()
