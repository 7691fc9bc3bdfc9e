"""Convergence with resolution: hydrostatic tank, Poiseuille, Martin & Moyce front and back-wall height, Buchner
and Lobovsky far-wall pressure, each at three spacings that halve, with the observed order of each refinement.

Writes studies/results/convergence.json (quick: convergence_quick.json), a log-log plot of error against dp per
case and the dam-break and pressure signals against the measurements (jaxsph/apps/convergence.py says what each
error is).

    .venv/bin/python studies/convergence.py           # the full study (finest: a/100 dam break, H/80 pressure)
    .venv/bin/python studies/convergence.py --quick   # the coarse set of `jaxsph study convergence --quick`
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.apps import convergence, studies  # noqa: E402

if __name__ == "__main__":
    studies.script_main(convergence.convergence, __doc__, ROOT / "studies" / "results")
