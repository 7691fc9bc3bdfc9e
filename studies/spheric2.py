"""SPHERIC Test 2 against MARIN's measurements at the study's resolution: ``validate_spheric2`` (gauges H1-H4,
front arrivals, P1) and the plots of the whole measured record with the simulated one.

Writes studies/results/spheric2_dp<dp>.json (command, date, git commit, CPU, the validation result) and
spheric2_dp<dp>_gauges.png, spheric2_dp<dp>_p1.png.

    .venv/bin/python studies/spheric2.py --dp 0.05            # the committed study (t_end 1.5 s)
    .venv/bin/python studies/spheric2.py --dp 0.04 --t-end 1.5   # finer (not run here)
    .venv/bin/python studies/spheric2.py --replot studies/results/spheric2_dp0.05.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph.apps import validate as v  # noqa: E402
from jaxsph.apps.provenance import cpu_model  # noqa: E402
from jaxsph.io.atomic import to_jsonable, write_json  # noqa: E402

OUT = ROOT / "studies" / "results"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def plot(res: dict, stem: Path):
    """Gauges H1-H4 and P1 against the measurements (the whole measured record; the simulated one to t_end)."""
    ref, pref = v.spheric2_reference()
    s = res["series"]
    t = np.asarray(s["t"])
    fig, axs = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for ax, g in zip(axs, ("H4", "H3", "H2", "H1")):
        c = res["comparison"]["gauges"][g]
        ax.plot(ref["t"], ref[g], "k-", lw=1, label="MARIN (Kleefsman et al. 2005)")
        ax.plot(t, s[g], "C0-", lw=1.2, label=f"jaxsph dp = {res['dp']:g} m")
        ax.set_ylabel(f"{g} (m)")
        txt = f"RMS t<=1.5 s: {c['rms_m']:.4f} m, whole simulated record: {c['rms_whole_m']:.4f} m"
        if c.get("arrival_s") is not None:
            txt += f"; arrival {c['arrival_s']:.3f} s (MARIN {c['ref_arrival_s']:.3f} s)"
        ax.set_title(txt, fontsize=8)
        ax.axvline(t[-1], color="0.6", ls=":", lw=0.8)
    axs[0].legend(fontsize=8, loc="upper right")
    axs[-1].set_xlabel("t (s)")
    fig.suptitle("SPHERIC Test 2: water heights")
    fig.tight_layout()
    fig.savefig(f"{stem}_gauges.png", dpi=110)
    plt.close(fig)

    rgh = 1000.0 * 9.81 * 0.55
    ps = res["p1_series"]
    tp, pp = np.asarray(ps["t"]), np.asarray(ps["p"])
    pf = v.moving_average(tp, pp, v.SPHERIC2_P1_FILTER_S)
    c = res["comparison"]["P1"]
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(pref["t"], pref["p"] / rgh, "k.-", lw=1, label="Kleefsman et al. 2005 P1")
    ax.plot(tp, pp / rgh, color="C0", alpha=0.35, lw=0.6, label="jaxsph P1, every step")
    ax.plot(tp, pf / rgh, color="C0", lw=1.2, label=f"jaxsph P1, {1000 * v.SPHERIC2_P1_FILTER_S:g} ms moving average")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("P / (rho g H)")
    ttl = "SPHERIC Test 2: pressure P1"
    if c["arrival_s"] is not None:
        ttl += (f"; arrival {c['arrival_s']:.3f} s (ref {c['ref_arrival_s']:.3f} s), first peak "
                f"{c['peak_pa'] / rgh:.2f} (ref {c['ref_peak_pa'] / rgh:.2f})")
    ax.set_title(ttl, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(f"{stem}_p1.png", dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dp", type=float, default=0.05)
    ap.add_argument("--t-end", type=float, default=1.5)
    ap.add_argument("--set", action="append", default=[], help="further key=value settings")
    ap.add_argument("--replot", help="redraw the plots of a committed JSON")
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args(argv)
    if a.replot:
        res = json.loads(Path(a.replot).read_text())
        plot(res["result"], Path(a.replot).with_suffix(""))
        return
    ov = {"dp": a.dp, "t_end": a.t_end}
    ov.update(dict(kv.split("=", 1) for kv in a.set))
    t0 = time.perf_counter()
    res = v.validate_spheric2(ov, progress=True)
    out = {"command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
           "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "git_commit": _commit(), "cpu_model": cpu_model(), "cpu_note": "2 cores, shared with other jobs",
           "study_wall_time_s": time.perf_counter() - t0, "result": res}
    stem = Path(a.out) / f"spheric2_dp{a.dp:g}"
    write_json(f"{stem}.json", to_jsonable(out))
    plot(res, stem)
    print(json.dumps({k: res[k] for k in ("error", "passed", "criteria", "wall_time_s", "n_particles")}))


if __name__ == "__main__":
    main()
