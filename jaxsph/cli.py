"""Command line: ``jaxsph run | sweep | validate | calibrate | study | bench``.

Every subcommand takes ``--set key=value`` (repeatable), ``--config FILE`` (TOML; --set overrides it),
``--out DIR`` and ``--json`` (exactly one JSON object on stdout; progress and logs go to stderr).  Bad input
exits with code 2 and one line naming the field and what is allowed, and writes nothing.

Precision: JAX starts in float32 and the library refuses ``dtype = float64`` while x64 is off.  The CLI switches
x64 on (``jaxsph.enable_x64()``) before a command builds any array when its resolved settings ask for float64:
``--set dtype=float64`` (or ``dtype`` in ``--config``), or a scene whose default dtype is float64 (dem_impact,
dem_bounce, calibrate eos).
"""

from __future__ import annotations

import argparse
import datetime
import importlib
from importlib.metadata import PackageNotFoundError, version
import json
import math
import sys
import time
from pathlib import Path

import tomllib

from jaxsph import enable_x64
from jaxsph.apps import column_collapse as collapse
from jaxsph.apps import convergence
from jaxsph.apps import dem_validate as dv
from jaxsph.apps import studies
from jaxsph.apps import validate as v
from jaxsph.apps.bench import bench
from jaxsph.apps.calibrate import CalibrationConfig, calibrate
from jaxsph.apps.dem_validate import sweep_dem_bounce, validate_dem_impact
from jaxsph.apps.provenance import cpu_model, git_commit
from jaxsph.apps.energy_budget import energy_budget_study
from jaxsph.apps.waterfall_study import (SENSITIVITIES, SPINUP_S, TRANSIENT_S, WINDOW_S, run_waterfall,
                                         sweep_waterfall)
from jaxsph.config import ConfigError, override, parse_sets, to_dict
from jaxsph.flags import SimulationError
from jaxsph.io import animate_particles
from jaxsph.io.atomic import to_jsonable
from jaxsph.io.frames import read_frames
from jaxsph.io.plots import plot_particles
from jaxsph.io.restart import read_restart
from jaxsph.run import RunDir, simulate
from jaxsph.run.rundir import RESTART_FILE
from jaxsph.scenes.common import frame_fields
from jaxsph.scenes.tank_bodies import frame_fields as body_frame_fields
from jaxsph.apps.dem_chung_ooi import validate_dem_chung_ooi

SPH_SCENES = ("hydrostatic", "dam_break", "poiseuille", "waterfall", "spheric2", "dam_break_debris", "floating")
DEM_SCENES = ("dem_impact", "dem_bounce", "dem_pile")


class UsageError(ConfigError):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        raise UsageError(message)


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def _overrides(args) -> dict:
    values = {}
    if getattr(args, "config", None):
        path = Path(args.config)
        if not path.is_file():
            raise ConfigError(f"--config: file not found: {path}")
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"--config: {path} is not valid TOML ({e})") from None
        values.update({k: v for k, v in data.items()})
    values.update(parse_sets(args.set))
    return values


SUMMARY_SKIP = ("series", "settings", "config", "paper", "frames_list")  # long or nested: in summary.json only


def _short(value):
    """A result value as a short string, or None when it is too long for the summary (series, nested tables)."""
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (int, str)):
        text = str(value)
        return text if len(text) <= 100 else None
    if isinstance(value, (list, tuple)) and len(value) <= 8 and all(isinstance(v, (int, float, str)) for v in value):
        return "[" + ", ".join(_short(v) for v in value) + "]"
    return None


def summary_lines(obj: dict) -> list:
    """The human summary of a command's result: its scalar figures, flags and output paths as aligned lines, a
    table of validation cases, never the per-step series (those are in the JSON and the files written)."""
    lines = []
    cases = obj.get("cases") if isinstance(obj, dict) else None
    if isinstance(cases, list) and cases and all(isinstance(c, dict) for c in cases):
        lines.append(f"{'case':<22} {'error':>12} {'tolerance':>12}  passed")
        for c in cases:
            err, tol = c.get("error", c.get("rel_error")), c.get("tolerance")
            lines.append(f"{str(c.get('case', '?')):<22} {_short(err) if err is not None else '-':>12} "
                         f"{_short(tol) if not isinstance(tol, dict) and tol is not None else '-':>12}  "
                         f"{c.get('passed')}")
    items = [(k, _short(v)) for k, v in (obj.items() if isinstance(obj, dict) else [])
             if k not in SUMMARY_SKIP and k != "cases"]
    items = [(k, v) for k, v in items if v is not None]
    width = max((len(k) for k, _ in items), default=0)
    lines.extend(f"{k:<{width}}  {v}" for k, v in items)
    return lines


def _emit(args, obj):
    """``--json``: exactly one JSON object on stdout; ``-v``: the whole result, indented; ``-q``: nothing; else the
    short summary (``summary_lines``)."""
    if args.json:
        print(json.dumps(to_jsonable(obj)))
    elif getattr(args, "verbose", False):
        print(json.dumps(to_jsonable(obj), indent=2))
    elif not getattr(args, "quiet", False):
        print("\n".join(summary_lines(to_jsonable(obj))))


def _sph_module(scene):
    return importlib.import_module(f"jaxsph.scenes.{scene}")


def _config_class(mod):
    return next(v for k, v in vars(mod).items() if k.endswith("Config") and isinstance(v, type)
                and v.__module__ == mod.__name__)


def _x64_for(cfg):
    """Switch x64 on if the resolved config ``cfg`` asks for float64 (called before the command builds arrays)."""
    if getattr(cfg, "dtype", None) == "float64":
        enable_x64()


def resolve_config(scene, overrides):
    """The scene's config with overrides applied (validated): raises ConfigError."""
    mod = _sph_module(scene)
    return mod, override(_config_class(mod)(), overrides)


def _resume_args(args):
    """Scene and settings of the run in ``--resume DIR`` (its run.json and config.toml)."""
    d = Path(args.resume)
    meta_path, cfg_path = d / "run.json", d / "config.toml"
    if not (meta_path.is_file() and cfg_path.is_file() and (d / RESTART_FILE).is_file()):
        raise ConfigError(f"--resume: {d} holds no resumable run (run.json, config.toml and {RESTART_FILE} needed)")
    read_restart(d / RESTART_FILE)  # a truncated or foreign restart file is refused before anything runs
    try:
        meta = json.loads(meta_path.read_text())
        scene = meta["scene"]
    except (json.JSONDecodeError, KeyError, TypeError):
        raise ConfigError(f"--resume: {meta_path} is not the run.json of a jaxsph run") from None
    args.scene = scene
    args.frames = meta.get("frames", args.frames)
    args.out = str(d)
    args.config = str(cfg_path)
    args.set = []
    return True


def cmd_run(args):
    resume = _resume_args(args) if args.resume else False
    scene = args.scene
    if scene is None:
        raise UsageError("run: a scene is required (or --resume DIR)")
    if scene not in SPH_SCENES + DEM_SCENES:
        raise ConfigError(f"scene: unknown '{scene}', allowed: {', '.join(SPH_SCENES + DEM_SCENES)}")
    ov = _overrides(args)
    mod, cfg = resolve_config(scene, ov)
    _x64_for(cfg)
    if scene == "waterfall":
        return run_waterfall(ov, Path(args.out) if args.out else Path("runs/waterfall"), progress=not (args.json or args.quiet),
                             n_frames=args.frames if resume else 22, resume=resume, gif=args.animate)
    if scene in DEM_SCENES:
        if scene == "dem_pile":
            out = Path(args.out) if args.out else Path("runs/dem_pile")
            return dv.run_dem_pile(ov, progress=not (args.json or args.quiet), out_dir=out, frames=args.frames, resume=resume,
                                   animate=args.animate)
        if scene == "dem_impact":
            return dv.validate_dem_impact(overrides=ov)
        return dv.sweep_dem_bounce([cfg.restitution], ov)
    setup = mod.build(cfg)
    out = Path(args.out) if args.out else Path("runs") / scene
    return run_sph(scene, cfg, setup, out, progress=not (args.json or args.quiet), frames=args.frames, resume=resume,
                   animate=args.animate)


def run_sph(scene, cfg, setup, out: Path, progress=True, frames=20, resume=False, animate=False):
    """Run an SPH setup with frames for ParaView, a snapshot PNG and summary.json in ``out``; ``animate``: also
    ``animation.gif`` of the frames (particles coloured by speed; after a resume, of all frames on disk)."""
    every = max(1, setup.n_steps // max(frames, 1)) if frames else 0
    rd = RunDir(out, scene=scene, config=cfg, frames=frames, resume=resume)
    fields = frame_fields(setup.model.physics) if setup.model.physics.bodies is None else body_frame_fields(setup)
    res = simulate(setup, frames=rd.frames(every, fields), restart=rd.restart(),
                   progress=progress, segment_steps=None if every else max(1, setup.n_steps // 20))
    rd.close()
    rd.write_final_state(res.state)
    last = res.frames[-1][1] if res.frames else None
    if last is not None:
        plot_particles(out / "final.png", last["pos"], last["speed"], f"{scene} t = {res.n_steps * float(setup.params.dt):.3g} s",
                       is_fluid=last["is_fluid"], body_id=last.get("body_id"))
    if animate and res.frames:
        series = read_frames(out / "particles.pvd") if resume else res.frames  # resumed: the whole run from disk
        animate_particles(out / "animation.gif", series, title=scene, max_frames=60)
    summary = dict(scene=scene, n_particles=int(setup.state0.pos.shape[0]), n_steps=res.n_steps,
                   dt=float(setup.params.dt), t_end=res.n_steps * float(setup.params.dt),
                   wall_time_s=res.wall_time_s, compile_time_s=res.compile_time_s,
                   particle_steps_per_s=setup.state0.pos.shape[0] * res.n_steps / max(res.wall_time_s, 1e-9),
                   neighbor_capacity=res.capacity, regrows=res.regrows, wall_crossings=int(res.health.crossings),
                   config=to_dict(cfg), out=str(out))
    rd.write_summary(summary)
    return summary


def cmd_validate(args):
    cases = dict(v.CASES)

    def dem_impact(overrides=None, progress=False):
        _x64_for(resolve_config("dem_impact", overrides or {})[1])
        return validate_dem_impact(overrides=overrides)
    cases["dem_impact"] = dem_impact

    def dem_chung_ooi(overrides=None, progress=False):
        if overrides:
            raise ConfigError("--set: dem_chung_ooi takes no settings (each test uses its published values)")
        enable_x64()  # the tests run in float64 (the impact tests' scene, dem_impact, is a float64 scene)
        return validate_dem_chung_ooi()
    cases["dem_chung_ooi"] = dem_chung_ooi
    ov = _overrides(args)
    if args.case == "all":
        if ov:
            raise ConfigError("--set: not accepted with 'validate all' (set the fields of one case instead)")
        skipped = [] if args.include_slow else [n for n in v.SLOW_CASES if n in cases]
        results = []
        t0 = time.perf_counter()
        for name, fn in cases.items():
            if name in skipped:
                continue
            _log(f"validate {name} ...")
            results.append(fn(progress=False))
        command = "jaxsph validate all" + (" --include-slow" if args.include_slow else "") + (" --json" if args.json else "")
        return {"cases": results, "passed": all(r["passed"] for r in results),
                "failed": [r["case"] for r in results if not r["passed"]], "skipped": skipped,
                "wall_time_s": round(time.perf_counter() - t0, 1), "command": command,
                "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                "git_commit": git_commit(), "cpu_model": cpu_model()}
    if args.include_slow:
        raise ConfigError("--include-slow: only with 'validate all'")
    if args.case not in cases:
        raise ConfigError(f"case: unknown '{args.case}', allowed: {', '.join(cases)}, all")
    if args.case in v.CASES:
        _x64_for(resolve_config(v.CASE_SCENES.get(args.case, args.case), ov)[1])
    return cases[args.case](ov, progress=not (args.json or args.quiet))


def _floats(name, text):
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"--{name}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise ConfigError(f"--{name}: expected at least one number, got {text!r}")
    if any(not (0 < x < math.inf) for x in vals):
        raise ConfigError(f"--{name}: expected positive finite numbers, got {text!r}")
    return vals


def cmd_sweep(args):
    ov = _overrides(args)
    if args.scene == "waterfall":
        heights = _floats("heights", "0.35,0.45,0.55" if args.heights is None else args.heights)
        _, cfg = resolve_config("waterfall", ov)
        _x64_for(cfg)
        if args.batching == "map" and not args.no_autodiff:
            raise ConfigError("--batching: invalid value 'map' with autodiff, allowed: vmap, auto (or add --no-autodiff)")
        if args.sensitivity == "windowed" and args.batching == "map":
            raise ConfigError("--batching: 'map' carries no tangent; --sensitivity windowed runs its own batch, "
                              "allowed with it: auto")
        for name in ("window", "spinup", "transient"):
            v = getattr(args, name)
            if not (0 <= v < math.inf) or (name == "window" and v <= 0):
                raise ConfigError(f"--{name}: expected a finite time in s, {'> 0' if name == 'window' else '>= 0'}, "
                                  f"got {v}")
        return sweep_waterfall(heights, ov, Path(args.out) if args.out else Path("runs/waterfall_sweep"),
                               progress=not (args.json or args.quiet), autodiff=not args.no_autodiff, method=args.batching,
                               sensitivity=args.sensitivity, window_s=args.window, spinup_s=args.spinup,
                               transient_s=args.transient)
    if args.scene == "dem_bounce":
        es = _floats("restitution", "0.1,0.3,0.5,0.7,0.9" if args.restitution is None else args.restitution)
        if any(not 0.01 <= e <= 1 for e in es):
            raise ConfigError(f"--restitution: values must be in [0.01, 1], got {args.restitution!r}")
        _x64_for(resolve_config("dem_bounce", ov)[1])
        return sweep_dem_bounce(es, ov)
    raise ConfigError(f"scene: unknown '{args.scene}' for sweep, allowed: waterfall, dem_bounce")


def cmd_calibrate(args):
    if args.what != "eos":
        raise ConfigError(f"what: unknown '{args.what}', allowed: eos")
    cfg = override(CalibrationConfig(), _overrides(args))
    _x64_for(cfg)
    return calibrate(cfg, progress=not (args.json or args.quiet))


def cmd_study(args):
    out = Path(args.out) if args.out else None
    log = (lambda m: None) if args.json else _log
    if args.name == "error-vs-runtime":
        return studies.error_vs_runtime(quick=args.quick, out_dir=out, log=log)
    if args.name == "stability":
        return studies.stability(quick=args.quick, out_dir=out, log=log)
    if args.name == "convergence":
        return convergence.convergence(quick=args.quick, overrides=_overrides(args), out_dir=out, log=log)
    if args.name in ("column_collapse", "column-collapse"):
        return collapse.column_collapse(quick=args.quick, overrides=_overrides(args), out_dir=out, log=log)
    if args.name in ("energy-budget", "energy_budget"):
        return energy_budget_study(quick=args.quick, out_dir=out, log=log)
    raise ConfigError(f"study: unknown '{args.name}', allowed: error-vs-runtime, stability, convergence, "
                      "column-collapse, energy-budget")


def cmd_bench(args):
    return bench(_overrides(args), quick=args.quick)


def _version():
    """The installed distribution's version (``importlib.metadata``); "unknown" when jaxsph is not installed."""
    try:
        return version("jaxsph")
    except PackageNotFoundError:
        return "unknown"


def build_parser():
    p = _Parser(prog="jaxsph", description=__doc__.split("\n")[0])
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", parser_class=_Parser)

    def common(sp):
        sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a setting")
        sp.add_argument("--config", metavar="FILE", help="TOML file of settings (--set overrides it)")
        sp.add_argument("--out", metavar="DIR", help="output directory")
        sp.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
        sp.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors (the files are written)")
        sp.add_argument("-v", "--verbose", action="store_true", help="print the whole result as indented JSON")
        return sp

    r = common(sub.add_parser("run", help="run a scene"))
    r.add_argument("scene", nargs="?")
    r.add_argument("--frames", type=int, default=20, help="number of ParaView frames")
    r.add_argument("--resume", metavar="DIR", help="continue the killed run in DIR from its last checkpoint")
    r.add_argument("--animate", action="store_true", help="also write a GIF of the frames (coloured by speed)")
    r.set_defaults(fn=cmd_run)
    s = common(sub.add_parser("sweep", help="one vmapped batch over a parameter"))
    s.add_argument("scene")
    s.add_argument("--heights")
    s.add_argument("--restitution")
    s.add_argument("--no-autodiff", action="store_true", help="waterfall: dE/dH by the FD members only")
    s.add_argument("--batching", choices=("auto", "vmap", "map"), default="auto",
                   help="waterfall: one vmapped jit (needed for autodiff) or one batched simulation stepping "
                        "each chunk member after member (auto: map without autodiff)")
    s.add_argument("--sensitivity", choices=SENSITIVITIES, default="plain",
                   help="waterfall: dE/dH of the time mean by the jvp of the whole run (plain; diverges over a "
                        "chaotic run) or by windowed tangents restarted every --window s (windowed)")
    s.add_argument("--window", type=float, default=WINDOW_S, help="windowed: window length (s)")
    s.add_argument("--spinup", type=float, default=SPINUP_S, help="windowed: tangent spin-up before each window (s)")
    s.add_argument("--transient", type=float, default=TRANSIENT_S,
                   help="windowed: the plain tangent is used from t = 0 up to this time (s)")
    s.set_defaults(fn=cmd_sweep)
    v = common(sub.add_parser("validate", help="validation cases against analytic and measured references",
                              description="CASE: one case's name or 'all'. 'all' runs every case except the slow "
                                          "ones (spheric2, 16-35 min on 2 cores), which --include-slow adds."))
    v.add_argument("case", metavar="CASE")
    v.add_argument("--include-slow", action="store_true",
                   help="with 'all': also run the slow cases (spheric2); 'validate spheric2' runs it alone")
    v.set_defaults(fn=cmd_validate)
    c = common(sub.add_parser("calibrate", help="gradient-based calibration with optax"))
    c.add_argument("what")
    c.set_defaults(fn=cmd_calibrate)
    st = common(sub.add_parser("study", help="studies"))
    st.add_argument("name")
    st.add_argument("--quick", action="store_true")
    st.set_defaults(fn=cmd_study)
    b = common(sub.add_parser("bench", help="benchmarks (figures printed, not asserted)"))
    b.add_argument("--quick", action="store_true")
    b.set_defaults(fn=cmd_bench)
    return p


def main(argv=None):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "fn", None):
            raise UsageError("a subcommand is required: run, sweep, validate, calibrate, study, bench")
        if parse_sets(args.set).get("dtype") == "float64":  # before any array: bench and study take it too
            enable_x64()
        t0 = time.perf_counter()
        result = args.fn(args)
        if isinstance(result, dict) and "wall_time_s" not in result:
            result["wall_time_s"] = round(time.perf_counter() - t0, 3)
        _emit(args, result)
        return 0
    except ConfigError as e:
        print(f"jaxsph: error: {e}", file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"jaxsph: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxsph: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # SimulationError and friends: one line, non-zero
        if isinstance(e, SimulationError):
            print(f"jaxsph: {e}", file=sys.stderr)
            return 3
        raise


if __name__ == "__main__":
    sys.exit(main())
