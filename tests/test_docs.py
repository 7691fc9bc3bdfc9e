"""The documentation site builds with ``mkdocs build --strict`` (a broken link, a missing page or a missing API
reference fails), its generated tables hold the committed numbers, and the README and docs carry no dated history.

The build runs in this process (``mkdocs.commands.build``), so the scene configs that the settings tables are
generated from are imported once, like in the rest of the suite.
"""

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("this session", "last session", "previous session", "earlier build", "previous code", "last stop")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    from mkdocs.commands.build import build
    from mkdocs.config import load_config

    out = tmp_path_factory.mktemp("site")
    cfg = load_config(str(ROOT / "mkdocs.yml"), site_dir=str(out), strict=True)
    build(cfg)  # raises mkdocs.exceptions.Abort on any warning under strict
    return out


def _text(html: str) -> str:
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", html))


def test_site_builds_strict_with_the_key_pages(site):
    for page in ("index.html", "getting-started/index.html", "concepts/index.html", "scenes/waterfall/index.html",
                 "scenes/dem_pile/index.html", "performance/index.html", "gradients/index.html",
                 "api/run/index.html", "changelog/index.html", "settings/index.html"):
        assert (site / page).is_file(), page
    assert (site / "results" / "error_vs_runtime_dam_break.png").is_file()  # result pictures are published


def test_notebooks_are_published_with_their_stored_figures(site):
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        html = (site / "notebooks" / nb.stem / "index.html").read_text()
        assert "data:image/png;base64" in html, nb.name  # the stored output figure, not re-executed


def test_api_reference_documents_the_runner(site):
    html = (site / "api" / "run" / "index.html").read_text()
    for name in ("jaxsph.run.simulate", "jaxsph.run.rollout", "jaxsph.gradients.make_loss"):
        assert f'id="{name}"' in html, name


def test_generated_tables_hold_the_committed_numbers(site):
    perf = _text((site / "performance" / "index.html").read_text())
    bench = json.loads((ROOT / "studies" / "results" / "bench_full.json").read_text())
    rate = next(r for r in bench["sph_2d"] if r["n_particles"] == 10448)["particle_steps_per_s"]
    mantissa, exp = f"{rate:.2e}".split("e")
    assert f"{mantissa}·10" in perf and "studies/results/bench_full.json" in perf and "committed" in perf
    assert "CPU model and core count not recorded" in perf  # the bench JSON has no CPU model: the page says so

    val = _text((site / "scenes" / "dam_break" / "index.html").read_text())
    case = next(c for c in json.loads((ROOT / "studies/results/validate_all.json").read_text())["cases"]
                if c["case"] == "dam_break")
    assert f"{100 * case['error']:.3g} %" in val

    from jaxsph.config import describe
    from jaxsph.scenes.waterfall import WaterfallConfig

    wf = _text((site / "scenes" / "waterfall" / "index.html").read_text())
    for key, *_ in describe(WaterfallConfig):
        assert f" {key} " in wf, key


def test_committed_settings_page_equals_the_generator():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_settings", ROOT / "docs" / "make_settings.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert (ROOT / "docs" / "settings.md").read_text() == mod.settings_page(), "run: python docs/make_settings.py"


def test_readme_and_docs_carry_no_dated_history():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")), *sorted((ROOT / "jaxsph").rglob("*.py"))]
    hits = [f"{p.relative_to(ROOT)}: {phrase}" for p in files for phrase in FORBIDDEN
            if phrase in p.read_text().lower()]
    assert not hits, hits
    assert (ROOT / "README.md").stat().st_size <= 12 * 1024
