"""mkdocs hooks: tables rendered at build time from the typed configs and the committed result files.

A page asks for a table with an HTML comment (invisible where the markdown is read raw, e.g. on GitHub):

    <!-- jaxsph:settings dam_break -->          the scene's settings table (docs/make_settings.py)
    <!-- jaxsph:validation hydrostatic -->      one case of studies/results/validate_all.json (or "all")
    <!-- jaxsph:bench full -->                  studies/results/bench_full.json (or "quick": bench_quick.json)
    <!-- jaxsph:error-vs-runtime -->            studies/results/error_vs_runtime.json
    <!-- jaxsph:stability -->                   studies/results/stability.json
    <!-- jaxsph:waterfall-heights studies/results/X.json -->   a waterfall height sweep's mean zone energies
    <!-- jaxsph:provenance studies/results/X.json -->   the file's commit, date and machine
    <!-- jaxsph:column-collapse -->             studies/results/column_collapse.json

Every table states where its numbers come from: the file, the commit that last wrote it and its date (from
git), and the machine when the file records one (it says so when it does not).  Result pictures under
studies/results/ are published at results/... so pages can show them without copying them into docs/.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

from markdown.extensions import Extension
from markdown.preprocessors import Preprocessor
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "studies" / "results"
DIRECTIVE = re.compile(r"<!--\s*jaxsph:([\w-]+)\s*([^>]*?)\s*-->")



def _slots(row):
    """Neighbour slots per particle of a bench row (results written before the key spelling was unified carry
    ``neighbour_capacity`` / ``neighbours_per_particle``)."""
    for key in ("neighbor_capacity", "neighbors_per_particle", "neighbour_capacity", "neighbours_per_particle"):
        if key in row:
            return row[key]
    return None

def _load_make_settings():
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    spec = importlib.util.spec_from_file_location("_jaxsph_make_settings", ROOT / "docs" / "make_settings.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@lru_cache(maxsize=None)
def _json(rel: str):
    return json.loads((ROOT / rel).read_text())


@lru_cache(maxsize=None)
def _git(rel: str) -> tuple[str, str] | None:
    """(short commit, date) of the last commit that changed ``rel``, or None outside a git checkout."""
    try:
        out = subprocess.run(["git", "log", "-1", "--format=%h %ad", "--date=short", "--", rel], cwd=ROOT,
                             capture_output=True, text=True, timeout=30).stdout.split()
    except (OSError, subprocess.SubprocessError):
        return None
    return (out[0], out[1]) if len(out) == 2 else None


def provenance(rel: str) -> str:
    """One sentence: which file, which commit and date wrote it, and on which machine."""
    data = _json(rel)
    git = _git(rel)
    when = f"committed {git[1]} in `{git[0]}`" if git else "commit and date unknown (not a git checkout)"
    machine = None
    if isinstance(data, dict):
        machine = data.get("cpu_model") or data.get("cpu") or data.get("machine")
        device = data.get("device")
        if machine is None and device:
            machine = f"device `{device}`, CPU model and core count not recorded in the file"
    machine = machine or "not recorded in the file"
    return f"*Source: `{rel}`, {when}; machine: {machine}.*"


_SUP = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _g(x, digits=3) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}".replace(",", " ")
    if isinstance(x, float):
        if x == 0 or not math.isfinite(x):
            return str(x)
        if abs(x) >= 1e4 or abs(x) < 1e-3:
            m, e = f"{x:.{digits - 1}e}".split("e")
            return f"{m}·10{str(int(e)).translate(_SUP)}"
        return f"{x:.{digits}g}"
    return str(x).replace("|", "\\|")


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.3g} %"


def _table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r if isinstance(r, str) else _g(r) for r in row) + " |" for row in rows]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------- validation
def validation(which: str) -> str:
    rel = "studies/results/validate_all.json"
    cases = [c for c in _json(rel)["cases"] if which in ("", "all") or c["case"] == which]
    if not cases:
        raise ValueError(f"validation: no case {which!r} in {rel}")
    rows = []
    for c in cases:
        if c["case"] == "dem_impact":
            err = (f"δ_max {_pct(c['delta_max']['rel_error'])}, F_max {_pct(c['force_max']['rel_error'])}, "
                   f"t_c {_pct(c['contact_time']['rel_error'])}; e: "
                   + " / ".join(_pct(r["rel_error"]) for r in c["restitution"])
                   + " at " + " / ".join(f"{r['input']:g}" for r in c["restitution"]))
            tol = ", ".join(f"{k} {_pct(v)}" for k, v in c["tolerance"].items())
        else:
            err = _pct(c["error"])
            if "error_without_shift" in c:
                err += f" (shift {c['time_shift_T']:g} in T; {_pct(c['error_without_shift'])} unshifted)"
            if "v_max" in c:
                err += f"; max \\|v\\| {_g(c['v_max'])} m/s (tolerance {_g(c['v_max_tolerance'])})"
            if "peak_error" in c:
                err += (f"; first peak {_pct(c['peak_error'])} (tolerance {_pct(c['peak_tolerance'])}), arrival "
                        f"{_pct(c['arrival_error'])} (tolerance {_pct(c['arrival_tolerance'])})")
            if c.get("failed"):
                err += "; failed: " + ", ".join(c["failed"])
            tol = _pct(c["tolerance"])
        rows.append([c["case"], _g(c["metric"]), err, tol, _g(c["passed"]), c["n_particles"], c["n_steps"],
                     f"{c['wall_time_s']:.2g}", f"{c['compile_time_s']:.2g}"])
    table = _table(["case", "metric", "error", "tolerance", "passed", "particles", "steps", "wall (s)", "compile (s)"],
                   rows)
    return f"{table}\n\n{provenance(rel)} Regenerate with `jaxsph validate all --json`."


# ------------------------------------------------------------------------------------------------ benchmarks
def bench(which: str) -> str:
    rel = f"studies/results/bench_{which or 'full'}.json"
    d = _json(rel)
    out = []
    out.append("**SPH dam break, 2-D** (float32)\n\n" + _table(
        ["particles", "steps", "particle-steps/s", "ms/step", "neighbour slots", "compile (s)", "peak RSS (MB)"],
        [[r["n_particles"], r["n_steps"], r["particle_steps_per_s"], f"{r['step_ms']:.3g}", _slots(r),
          f"{r['compile_time_s']:.2g}", f"{r['peak_rss_mb']:.0f}"] for r in d["sph_2d"]]))
    for key, title in (("dem_2d", "DEM, 2-D"), ("dem_3d", "DEM, 3-D")):
        if key in d:
            out.append(f"**{title}** (Hertz, float32)\n\n" + _table(
                ["particles", "friction", "contact list", "steps", "particle-steps/s", "neighbour slots",
                 "compile (s)"],
                [[r["n_particles"], _g(r["friction"]), f"{r.get('contact_list', 0.0):g}", r["n_steps"],
                  r["particle_steps_per_s"], _slots(r), f"{r['compile_time_s']:.2g}"] for r in d[key]]))
    cube = d.get("sph_3d_cube", [r for r in d.get("sph_3d", []) if "speed_over_c0" in r])
    flow = [r for r in d.get("sph_3d", []) if "speed_over_c0" not in r]
    if flow:
        out.append("**SPH, 3-D, SPHERIC Test 2 collapse** (moving flow, 3/4 wall particles; ms/step includes the "
                   "rebuilds)\n\n" + _table(
            ["particles", "steps", "particle-steps/s", "ms/step", "rebuild (ms)", "rebuilds / 100 steps",
             "neighbour slots"],
            [[r["n_particles"], r["n_steps"], r["particle_steps_per_s"], f"{r['step_ms']:.3g}",
              f"{r['rebuild_ms']:.3g}", f"{r['rebuilds_per_100_steps']:.3g}", _slots(r)] for r in flow]))
    if cube:
        out.append("**SPH, 3-D** (a box of random velocities: the larger speed rebuilds the list often)\n\n" + _table(
            ["particles", "speed / c₀", "steps", "particle-steps/s", "ms/step", "neighbour slots", "peak RSS (MB)"],
            [[r["n_particles"], f"{r['speed_over_c0']:g}", r["n_steps"], r["particle_steps_per_s"],
              f"{r['step_ms']:.3g}", _slots(r), f"{r['peak_rss_mb']:.0f}"] for r in cube]))
    if "vmap" in d:
        out.append("**Batches of sound speeds, SPH dam break** (`vmap`: one jit of the vmapped run)\n\n" + _table(
            ["batch", "particles", "steps", "s per member", "compile (s)"],
            [[r["batch"], r["n_particles"], r["n_steps"], f"{r['time_per_member_s']:.3g}",
              f"{r['compile_time_s']:.2g}"] for r in d["vmap"]]))
    if "batched" in d:
        out.append("**The batched driver** (`simulate(batched=True)`: each chunk member after member)\n\n" + _table(
            ["batch", "particles", "steps", "s per member", "one plain run (s)", "batch / B single runs"],
            [[r["batch"], r["n_particles"], r["n_steps"], f"{r['time_per_member_s']:.3g}", f"{r['single_run_s']:.3g}",
              f"{r['ratio_over_b_singles']:.3g}"] for r in d["batched"]]))
    if "grad" in d:
        out.append("**Gradient over its forward run** (dam break, one parameter)\n\n" + _table(
            ["particles", "steps", "mode", "checkpoint", "forward (s)", "gradient (s)", "gradient / forward"],
            [[r["n_particles"], r["n_steps"], r["gradient"], r["checkpoint"], f"{r['forward_s']:.3g}",
              f"{r['grad_s']:.3g}", f"{r['grad_over_forward']:.3g}"] for r in d["grad"]]))
    if "gather_vs_scatter" in d:
        g = d["gather_vs_scatter"]
        out.append(f"**Primitives** ({_g(g['n'])} rows × {g['k']} slots): gather {g['gather_ms']:.3g} ms, "
                   f"scatter-add {g['scatter_add_ms']:.3g} ms, `segment_sum` {g['segment_sum_ms']:.3g} ms.")
    command = "python studies/benchmarks.py" + (" --quick" if which == "quick" else "")
    out.insert(0, f"{provenance(rel)} Regenerate with `{command}` ({d['wall_time_s']:.0f} s for the whole bench).")
    return "\n\n".join(out)


# ------------------------------------------------------------------------------------ error against run time
def error_vs_runtime(_arg: str) -> str:
    rel = "studies/results/error_vs_runtime.json"
    d = _json(rel)
    rows = []
    for case, runs in d["cases"].items():
        keys = sorted({r["dp"] for r in runs if r["dp"] is not None}, reverse=True) or [None]
        for dp in keys:
            sel = [r for r in runs if r["dp"] == dp]
            fac = sorted({r["dt_factor"] for r in sel})
            lo, hi = fac[0], fac[-1]

            def pick(dtype, f, sel=sel):
                return next((r for r in sel if r["dtype"] == dtype and r["dt_factor"] == f), None)

            def err(dtype):
                a, b = pick(dtype, lo), pick(dtype, hi)
                return f"{_pct(a and a['error'])} / {_pct(b and b['error'])}"

            a, b = pick("float32", hi), pick("float64", hi)
            n = a or b
            rows.append([case, _g(dp), err("float32"), err("float64"),
                         f"{_g(a and a['wall_time_s'], 2)} / {_g(b and b['wall_time_s'], 2)}",
                         f"{n['n_particles']} × {n['n_steps']}"])
    table = _table(["case", "dp (m)", "error f32, factor lo / hi", "error f64, factor lo / hi", "wall f32 / f64 at hi (s)",
                    "particles × steps at hi"], rows)
    order = ", ".join(f"{k} {v:.2f}" for k, v in d["convergence_order"].items())
    best = "; ".join(f"{k}: dp {_g(v['dp'])}, factor {v['dt_factor']:g}, {v['dtype']} ({_pct(v['error'])} in "
                     f"{v['wall_time_s']:.2g} s)" for k, v in d["best_error_times_time"].items())
    return (f"{table}\n\nFactor lo / hi: the smallest and largest time-step factor of the case (SPH: CFL; DEM: "
            f"dt/t_c).  Convergence order in dp (float64, smallest factor): {order}.  Best error × wall time: "
            f"{best}.\n\n{provenance(rel)} Regenerate with `python studies/error_vs_runtime.py` "
            f"(reduced: `jaxsph study error-vs-runtime --quick --json`).")


# ------------------------------------------------------------------------------------------- convergence
def convergence(rel: str) -> str:
    d = _json(rel)
    rows = []
    for case, c in d["cases"].items():
        orders = iter(c["observed_order"])
        for k, r in enumerate(c["rows"]):
            order = None if k == 0 else next(orders)
            extra = ""
            if "error_shifted" in r:
                extra = f"shifted {_pct(r['error_shifted'])} at {r['time_shift_T']:.3g}"
            elif "peak_error" in r:
                extra = f"peak {r['peak_error']:+.0%}, arrival {r['arrival_error']:+.1%}"
            elif "error_incompressible" in r:
                extra = f"vs ρ₀g(H−y): {_pct(r['error_incompressible'])}"
            if r.get("failed"):
                extra = f"stopped: {r['failed']}"
            rows.append([case, _g(r["dp"]), _pct(r["error"]) if r["n_steps"] else "—", _g(order, 2), extra,
                         f"{_g(r['n_particles'])} × {_g(r['n_steps'])}", _g(r["wall_time_s"], 2)])
    table = _table(["case", "dp (m)", "error", "order", "also", "particles × steps", "wall (s)"], rows)
    return (f"{table}\n\nOrder: log₂(e_coarse / e_fine) against the row above.  {provenance(rel)} Regenerate with "
            f"`jaxsph study convergence{' --quick' if d.get('quick') else ''} --out studies/results` "
            f"({d['study_wall_time_s']:.0f} s).")


# ----------------------------------------------------------------------------------------------- stability
def stability(_arg: str) -> str:
    rel = "studies/results/stability.json"
    rows = [[c["name"], _g(c["completed"]), _g(c["nan_step"]), _g(c["max_density_error"]), _g(c["energy_drift"]),
             _g(c["wall_crossings"]), _g(c["dt"]), _g(c["outcome"])] for c in _json(rel)["cases"]]
    table = _table(["case", "completed", "NaN step", "max \\|ρ/ρ₀−1\\| (DEM: overlap/R)", "energy drift",
                    "wall crossings", "dt (s)", "outcome"], rows)
    return (f"{table}\n\n{provenance(rel)} Regenerate with `python studies/stability.py` "
            f"(reduced: `jaxsph study stability --quick --json`).")


# ------------------------------------------------------------------------------------ waterfall height sweep
def waterfall_heights(rel: str) -> str:
    d = _json(rel)
    r = d["default"]
    paper = dict(zip(d["paper"]["heights"], d["paper"]["E_mean"]))
    rows = [[f"{h:g}", f"{e:.2f}", f"{s:.2f}" if s is not None else "—", f"{m:.2f}", _g(paper.get(h), 4)]
            for h, e, s, m in zip(r["heights"], r["E_mean"], r.get("E_mean_steady") or [None] * len(r["heights"]),
                                  r["E_mean_smooth"])]
    table = _table(["H (m)", "E_mean (J/m), hard box, whole run", f"t ≥ {r.get('steady_from_s', 0.5):g} s",
                    "smooth window", "paper E (J)"], rows)
    return (f"{table}\n\nSlope {r['slope_J_per_m']:.1f} J/m per m"
            + (f" ({r['slope_steady_J_per_m']:.1f} over the steady part)" if r.get("slope_steady_J_per_m") else "")
            + f"; the paper {d['paper']['slope_J_per_m']:g} J per m.  {r['batch_members']} members of "
            f"{_g(r['n_particles'])} particles, {_g(r['n_steps'])} steps, one batched simulation ({r['batching']}) in "
            f"{r['wall_time_s']:.0f} s of stepping, {r['neighbor_regrows']} regrow to {r['neighbor_capacity']} slots, "
            f"peak RSS {r['peak_rss_mb'] / 1024:.2f} GB.\n\n{provenance(rel)}")


def column_collapse(rel: str) -> str:
    """The column-collapse study: run-out and final height against the reference per aspect ratio, the settling,
    the flank angle against mu and the AD / FD horizon."""
    rel = rel or "studies/results/column_collapse.json"
    d = _json(rel)
    rows = [[_g(r["aspect_ratio"]), _g(r["runout"]), _g(r["runout_reference"]), _pct(r["error"]),
             _g(r["final_height"]), _g(r["final_height_reference"]), _g(r["kinetic_over_potential"], 2),
             _g(r["settled"]), _g(r["passed"])] for r in d["rows"]]
    table = _table(["a = H₀/L₀", "(L∞−L₀)/L₀", "reference", "error", "H∞/L₀", "reference", "KE/PE₀ at end",
                    "settled", "passed"], rows)
    heap = _table(["μ", "flank angle (°)", "run-out", "settled"],
                  [[_g(r["mu"]), _g(r["angle_deg"]), _g(r["runout"]), _g(r["settled"])] for r in d["angle_of_repose"]])
    g = d["runout_grad_mu"]
    b = d["batch_vs_per_program"]
    return (f"{table}\n\nReference: {d['reference']}\n\n{heap}\n\n{d['angle_of_repose_method']}.\n\n"
            f"d(run-out)/dμ by forward-mode AD against central differences (float64, a = {g['aspect_ratio']:.3g}, "
            f"{g['n_particles']} discs): within {g['tolerance']:.0%} up to t = {g['horizon_s']:.3g} s "
            f"(free-fall time √(2H₀/g) = {g['t_free_fall_s']:.3g} s).  Vmapped batch "
            f"{b['vmapped_batch']['wall_time_s']:.1f} s against one program per ratio "
            f"{b['per_program']['wall_time_s']:.1f} s over the first {b['t_end_s']:g} s (compilation included).\n\n"
            f"{provenance(rel)} Regenerate with `python {d.get('command', 'studies/column_collapse.py').split('python ')[-1]}` "
            f"({d['study_wall_time_s']:.0f} s).")


def settings(name: str) -> str:
    return _load_make_settings().settings_table(name)


RENDER = {"settings": settings, "validation": validation, "bench": bench, "error-vs-runtime": error_vs_runtime,
          "stability": stability, "provenance": provenance, "waterfall-heights": waterfall_heights,
          "convergence": convergence, "column-collapse": column_collapse}


# ------------------------------------------------------------------------------------------------ mkdocs hooks
_ITEM = re.compile(r"^(\s*)[-*] \S")


class _ListAfterText(Preprocessor):
    """Docstrings start lists right after a line of text (``Two entry points:\\n- rollout ...``), which
    Python-Markdown renders as one paragraph; insert the blank line it needs (outside fenced code)."""

    def run(self, lines):
        out, fenced = [], False
        for line in lines:
            if line.lstrip().startswith(("```", "~~~")):
                fenced = not fenced
            m = _ITEM.match(line)
            if not fenced and m and out and out[-1].strip() and not _ITEM.match(out[-1]):
                prev_indent = len(out[-1]) - len(out[-1].lstrip())
                if prev_indent <= len(m.group(1)):
                    out.append("")
            out.append(line)
        return out


class _ListAfterTextExtension(Extension):
    def extendMarkdown(self, md):
        md.preprocessors.register(_ListAfterText(md), "jaxsph_list_after_text", 25)


@event_priority(100)  # before mkdocstrings reads the extensions for its docstring renderer
def on_config(config):
    config.markdown_extensions.append(_ListAfterTextExtension())
    return config


def on_files(files, config):
    """Publish the result pictures of studies/results/ at results/<path> and the notebooks of notebooks/ (stored
    with their outputs, rendered by mkdocs-jupyter) at notebooks/<name>/ (no copies in docs/)."""
    for png in sorted(RESULTS.rglob("*.png")):
        uri = "results/" + png.relative_to(RESULTS).as_posix()
        files.append(File(uri, src_dir=str(RESULTS.parent), dest_dir=config["site_dir"],
                          use_directory_urls=config["use_directory_urls"]))
    from mkdocs_jupyter.plugin import NotebookFile
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        f = File("notebooks/" + nb.name, src_dir=str(ROOT), dest_dir=config["site_dir"],
                 use_directory_urls=config["use_directory_urls"])
        files.append(NotebookFile(f, **config))
    return files


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri == "settings.md":
        return _load_make_settings().settings_page()

    def sub(m):
        kind, arg = m.group(1), m.group(2)
        if kind not in RENDER:
            raise ValueError(f"{page.file.src_uri}: unknown directive jaxsph:{kind}")
        return RENDER[kind](arg)

    return DIRECTIVE.sub(sub, markdown)
