"""Robust against adaptive RBF over payload 0-2 kg and Coulomb 10-40 N m (README figure).

python experiments/payload_sweep.py [--out out/payload_sweep] [--set key=value ...]
"""

import argparse
from pathlib import Path

from ara_jax.studies.payload import payload_study

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="out/payload_sweep")
    p.add_argument("--set", action="append", default=[])
    a = p.parse_args()
    payload_study(Path(a.out), Path(__file__).parent / "payload_sweep.toml", a.set)
