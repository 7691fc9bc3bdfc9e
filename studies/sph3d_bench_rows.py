"""The ``jaxsph bench`` ``sph_3d`` rows (``jaxsph.apps.bench.bench_spheric2``) at the given spacings, written to
studies/results/sph3d_bench_rows.json with the command, date, commit and CPU (issue 23 item 3).

    PYTHONPATH=. .venv/bin/python studies/sph3d_bench_rows.py 0.045 0.025
"""

import datetime
import subprocess
import sys
from pathlib import Path

import jax

from jaxsph.apps.bench import bench_spheric2
from jaxsph.apps.provenance import cpu_model
from jaxsph.io.atomic import write_json

ROOT = Path(__file__).resolve().parents[1]

if __name__ == "__main__":
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    rows = []
    for dp in (float(x) for x in sys.argv[1:]):
        rows.append(bench_spheric2(dp, steps=40 if dp >= 0.03 else 20))
        print(rows[-1], flush=True)
        write_json(ROOT / "studies/results/sph3d_bench_rows.json", dict(
            command="PYTHONPATH=. .venv/bin/python studies/sph3d_bench_rows.py " + " ".join(sys.argv[1:]),
            date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), commit=commit,
            cpu=cpu_model(), note="machine shared with other jobs (load average 5-9 on 2 cores)",
            jax=jax.__version__, sph_3d=rows))
