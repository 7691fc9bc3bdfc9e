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
import json
import sys
import time
import tomllib
from pathlib import Path

from jaxsph import enable_x64
from jaxsph.config import ConfigError, parse_sets, to_dict, to_toml

SPH_SCENES = ("hydrostatic", "dam_break", "poiseuille", "waterfall")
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


def _emit(args, obj):
    from jaxsph.io.atomic import to_jsonable
    if args.json:
        print(json.dumps(to_jsonable(obj)))
    else:
        _log(json.dumps(to_jsonable(obj), indent=2))


def _sph_module(scene):
    import importlib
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
    from jaxsph.config import override
    mod = _sph_module(scene)
    return mod, override(_config_class(mod)(), overrides)


def _resume_args(args):
    """Scene and settings of the run in ``--resume DIR`` (its run.json and config.toml)."""
    d = Path(args.resume)
    meta_path, cfg_path = d / "run.json", d / "config.toml"
    if not (meta_path.is_file() and cfg_path.is_file() and (d / "checkpoint.npz").is_file()):
        raise ConfigError(f"--resume: {d} holds no resumable run (run.json, config.toml and checkpoint.npz needed)")
    meta = json.loads(meta_path.read_text())
    args.scene = meta["scene"]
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
        from jaxsph.waterfall import run_waterfall
        return run_waterfall(ov, Path(args.out) if args.out else Path("runs/waterfall"), progress=not args.json,
                             n_frames=args.frames if resume else 22, resume=resume, gif=args.animate)
    if scene in DEM_SCENES:
        from jaxsph.dem import validate as dv
        if scene == "dem_pile":
            out = Path(args.out) if args.out else Path("runs/dem_pile")
            return dv.run_dem_pile(ov, progress=not args.json, out_dir=out, frames=args.frames, resume=resume,
                                   animate=args.animate)
        if scene == "dem_impact":
            return dv.validate_dem_impact(overrides=ov)
        return dv.sweep_dem_bounce([cfg.restitution], ov)
    setup = mod.build(cfg)
    out = Path(args.out) if args.out else Path("runs") / scene
    return run_sph(scene, cfg, setup, out, progress=not args.json, frames=args.frames, resume=resume,
                   animate=args.animate)


def run_sph(scene, cfg, setup, out: Path, progress=True, frames=20, resume=False, animate=False):
    """Run an SPH setup with frames for ParaView, a snapshot PNG and summary.json in ``out``; ``animate``: also
    ``animation.gif`` of the frames (particles coloured by speed; after a resume, of all frames on disk)."""
    from jaxsph.io.atomic import atomic_write_text, write_json
    from jaxsph.io.frames import FrameWriter
    from jaxsph.io.plots import plot_particles
    from jaxsph.run import simulate
    from jaxsph.scenes.common import frame_fields
    import numpy as np
    out.mkdir(parents=True, exist_ok=True)
    if not resume:
        atomic_write_text(out / "config.toml", f"# scene: {scene}\n" + to_toml(cfg))
        write_json(out / "run.json", {"scene": scene, "frames": frames})
    every = max(1, setup.n_steps // max(frames, 1)) if frames else 0
    writer = FrameWriter(out, append=resume)
    res = simulate(setup.model, setup.params, setup.state0, setup.consts, setup.n_steps, frame_every=every,
                   frame_fields=frame_fields(setup.model.physics), progress=progress,
                   on_frame=lambda k, fr: None if (resume and k == 0) else writer.write(k, fr[0], fr[1]),
                   checkpoint_path=out / "checkpoint.npz", resume=resume,
                   segment_steps=None if every else max(1, setup.n_steps // 20))
    writer.close(prune=True)
    from jaxsph.io.atomic import atomic_path
    with atomic_path(out / "final_state.npz") as tmp:
        np.savez(tmp, **{k: np.asarray(v) for k, v in res.state._asdict().items() if v is not None})
    last = res.frames[-1][1] if res.frames else None
    if last is not None:
        plot_particles(out / "final.png", last["pos"], last["speed"], f"{scene} t = {res.n_steps * float(setup.params.dt):.3g} s",
                       is_fluid=last["is_fluid"])
    if animate and res.frames:
        from jaxsph.io import animate_particles
        from jaxsph.io.frames import read_frames
        series = read_frames(out / "particles.pvd") if resume else res.frames  # resumed: the whole run from disk
        animate_particles(out / "animation.gif", series, title=scene, max_frames=60)
    summary = dict(scene=scene, n_particles=int(setup.state0.pos.shape[0]), n_steps=res.n_steps,
                   dt=float(setup.params.dt), t_end=res.n_steps * float(setup.params.dt),
                   wall_time_s=res.wall_time_s, compile_time_s=res.compile_time_s,
                   particle_steps_per_s=setup.state0.pos.shape[0] * res.n_steps / max(res.wall_time_s, 1e-9),
                   neighbour_capacity=res.capacity, regrows=res.regrows, wall_crossings=int(res.health.crossings),
                   config=to_dict(cfg), out=str(out))
    write_json(out / "summary.json", summary)
    return summary


def cmd_validate(args):
    from jaxsph import validate as v
    cases = dict(v.CASES)

    def dem_impact(overrides=None, progress=False):
        from jaxsph.dem.validate import validate_dem_impact
        _x64_for(resolve_config("dem_impact", overrides or {})[1])
        return validate_dem_impact(overrides=overrides)
    cases["dem_impact"] = dem_impact
    ov = _overrides(args)
    if args.case == "all":
        if ov:
            raise ConfigError("--set: not accepted with 'validate all' (set the fields of one case instead)")
        results = []
        for name, fn in cases.items():
            _log(f"validate {name} ...")
            results.append(fn(progress=False))
        return {"cases": results, "passed": all(r["passed"] for r in results)}
    if args.case not in cases:
        raise ConfigError(f"case: unknown '{args.case}', allowed: {', '.join(cases)}, all")
    if args.case in v.CASES:
        _x64_for(resolve_config(args.case, ov)[1])
    return cases[args.case](ov, progress=not args.json)


def _floats(name, text):
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"--{name}: expected comma-separated numbers, got {text!r}") from None
    if not vals or any(not (x > 0) for x in vals):
        raise ConfigError(f"--{name}: expected positive numbers, got {text!r}")
    return vals


def cmd_sweep(args):
    ov = _overrides(args)
    if args.scene == "waterfall":
        heights = _floats("heights", args.heights or "0.35,0.45,0.55")
        _, cfg = resolve_config("waterfall", ov)
        _x64_for(cfg)
        if args.batching == "map" and not args.no_autodiff:
            raise ConfigError("--batching: invalid value 'map' with autodiff, allowed: vmap, auto (or add --no-autodiff)")
        from jaxsph.waterfall import sweep_waterfall
        return sweep_waterfall(heights, ov, Path(args.out) if args.out else Path("runs/waterfall_sweep"),
                               progress=not args.json, autodiff=not args.no_autodiff, method=args.batching)
    if args.scene == "dem_bounce":
        es = _floats("restitution", args.restitution or "0.1,0.3,0.5,0.7,0.9")
        if any(e > 1 for e in es):
            raise ConfigError(f"--restitution: values must be in (0, 1], got {args.restitution!r}")
        _x64_for(resolve_config("dem_bounce", ov)[1])
        from jaxsph.dem.validate import sweep_dem_bounce
        return sweep_dem_bounce(es, ov)
    raise ConfigError(f"scene: unknown '{args.scene}' for sweep, allowed: waterfall, dem_bounce")


def cmd_calibrate(args):
    if args.what != "eos":
        raise ConfigError(f"what: unknown '{args.what}', allowed: eos")
    from jaxsph.calibrate import CalibrationConfig, calibrate_eos
    from jaxsph.config import override
    ov = _overrides(args)
    _x64_for(override(CalibrationConfig(), ov))
    return calibrate_eos(ov, progress=not args.json)


def cmd_study(args):
    from jaxsph import studies
    out = Path(args.out) if args.out else None
    log = (lambda m: None) if args.json else _log
    if args.name == "error-vs-runtime":
        return studies.error_vs_runtime(quick=args.quick, out_dir=out, log=log)
    if args.name == "stability":
        return studies.stability(quick=args.quick, out_dir=out, log=log)
    raise ConfigError(f"study: unknown '{args.name}', allowed: error-vs-runtime, stability")


def cmd_bench(args):
    from jaxsph.bench import bench
    return bench(_overrides(args), quick=args.quick)


def build_parser():
    p = _Parser(prog="jaxsph", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", parser_class=_Parser)

    def common(sp):
        sp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a setting")
        sp.add_argument("--config", metavar="FILE", help="TOML file of settings (--set overrides it)")
        sp.add_argument("--out", metavar="DIR", help="output directory")
        sp.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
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
    s.set_defaults(fn=cmd_sweep)
    v = common(sub.add_parser("validate", help="validation cases against analytic and measured references"))
    v.add_argument("case")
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
        from jaxsph.flags import SimulationError
        if isinstance(e, SimulationError):
            print(f"jaxsph: {e}", file=sys.stderr)
            return 3
        raise


if __name__ == "__main__":
    sys.exit(main())
