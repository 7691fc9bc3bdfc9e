"""Granular column collapse (issue #22 item 3): run-out (L_inf - L0)/L0 and final height H_inf/L0 of 2-D disc
columns at six aspect ratios in [0.5, 8] (one vmapped batch of equal particle count) against the planar scaling of
Lube et al. 2005, the settling of each deposit (KE < 1e-6 of the initial potential energy), a run at half the
Young's modulus, the flank angle of a low column's deposit against mu, d(front)/d mu by AD against central finite
differences (float64) and the vmapped batch against one program per ratio.

Writes studies/results/column_collapse.json (quick: column_collapse_quick.json) and column_collapse.png, with the
command, date, git commit, CPU model and wall time.

    .venv/bin/python studies/column_collapse.py           # the committed study
    .venv/bin/python studies/column_collapse.py --quick   # the reduced set of `jaxsph study column_collapse --quick`
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.apps.column_collapse import column_collapse, write  # noqa: E402
from jaxsph.apps.provenance import cpu_model  # noqa: E402


def _commit():
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="reduced set (about a minute)")
    ap.add_argument("--out", default=str(ROOT / "studies" / "results"), help="output directory")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = column_collapse(quick=a.quick, log=lambda m: print(m, file=sys.stderr, flush=True))
    res.update(command="python studies/column_collapse.py" + (" --quick" if a.quick else ""),
               date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               commit=_commit(), cpu_model=cpu_model(), wall_time_s=time.perf_counter() - t0)
    write(a.out, res)
    return res


if __name__ == "__main__":
    main()
