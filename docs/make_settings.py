"""Writes docs/settings.md: every scene's settings with units, allowed values and meaning (the --set reference)."""

import importlib
from pathlib import Path

from jaxsph.config import describe

SCENES = ["hydrostatic", "dam_break", "poiseuille", "waterfall", "dem_impact", "dem_bounce", "dem_pile"]

if __name__ == "__main__":
    out = ["# Settings reachable with `--set key=value` (and `--config FILE.toml`)", ""]
    for name in SCENES:
        mod = importlib.import_module(f"jaxsph.scenes.{name}")
        cls = next(v for k, v in vars(mod).items() if k.endswith("Config") and isinstance(v, type)
                   and v.__module__ == mod.__name__)
        out += [f"## {name}", "", "| key | default | units | allowed | meaning |", "|---|---|---|---|---|"]
        out += [f"| {k} | {d} | {u} | {a} | {doc} |" for k, d, u, a, doc in describe(cls)]
        out.append("")
    Path(__file__).with_name("settings.md").write_text("\n".join(out))
