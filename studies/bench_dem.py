"""DEM particle-steps per second at 10 000 particles, 2-D and 3-D, with and without friction (float32), written to
``studies/results/bench_dem.json`` with the command, date, commit and CPU model.

    python studies/bench_dem.py [--repeats 3]

Each row is ``jaxsph.apps.dem_validate.bench_dem`` (a periodic random packing, contacts everywhere, Hertz normal
law, Hertz-Mindlin tangential law with friction); the best of ``--repeats`` calls is kept.  The friction cases are
run twice: the tangential law on every neighbour slot (the default, ``contact_list`` 0) and on a contact list of
``BENCH_CONTACT_LIST`` contacts per particle (``DEMPhysics.contact_list``).
"""

import argparse
import datetime
import subprocess
from pathlib import Path

from jaxsph.apps.provenance import cpu_model
from jaxsph.apps.dem_validate import BENCH_CONTACT_LIST, bench_dem
from jaxsph.io.atomic import write_json

ROOT = Path(__file__).resolve().parents[1]



def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "studies/results/bench_dem.json"))
    args = ap.parse_args()
    rows = []
    for dim in (2, 3):
        for friction, clist in ((False, 0.0), (True, 0.0), (True, BENCH_CONTACT_LIST)):
            runs = [bench_dem(10_000, friction=friction, dim=dim, contact_list=clist) for _ in range(args.repeats)]
            best = max(runs, key=lambda r: r["particle_steps_per_s"])
            rows.append({"dim": dim, "friction": friction, "contact_list": clist, "n_particles": 10_000,
                         "particle_steps_per_s": best["particle_steps_per_s"],
                         "all_particle_steps_per_s": [r["particle_steps_per_s"] for r in runs],
                         "target": best.get("target"), "passed": best.get("passed")})
            print(rows[-1], flush=True)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    out = {"command": "python studies/bench_dem.py --repeats %d" % args.repeats,
           "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "commit": commit,
           "cpu": cpu_model(), "dtype": "float32", "rows": rows}
    write_json(Path(args.out), out)


if __name__ == "__main__":
    main()
