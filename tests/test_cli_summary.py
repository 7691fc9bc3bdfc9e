"""The command line's human output: a short summary of the key figures without --json (never the per-step
series), nothing with -q, the whole result with -v.  In-process through cli.main."""

import json

from jaxsph import cli

RUN = ["run", "dam_break", "--set", "dp=0.009525", "--set", "t_end=0.01", "--frames", "2"]


def test_summary_keeps_figures_and_drops_series():
    result = {"case": "waterfall", "E_mean": 23.8312345, "n_steps": 4400, "flags_seen": "none", "out": "runs/w",
              "series": {"t": list(range(400)), "E_zone": [1.0] * 400}, "zone": [0.1, 0.2, 0.3, 0.4],
              "settings": {"dp": 0.0125}, "health": [{"flags": "none"}]}
    lines = cli.summary_lines(result)
    text = "\n".join(lines)
    assert "E_mean" in text and "23.8312" in text and "4400" in text and "runs/w" in text and "[0.1, 0.2" in text
    assert "series" not in text and "settings" not in text and "health" not in text
    assert len(lines) == 6


def test_summary_tables_validation_cases():
    result = {"cases": [{"case": "hydrostatic", "error": 0.003, "tolerance": 0.02, "passed": True},
                        {"case": "dam_break", "error": 0.027, "tolerance": 0.1, "passed": True}], "passed": True}
    lines = cli.summary_lines(result)
    assert lines[0].split() == ["case", "error", "tolerance", "passed"]
    assert lines[1].split() == ["hydrostatic", "0.003", "0.02", "True"] and lines[-1].split() == ["passed", "True"]


def test_run_prints_a_short_summary_quiet_nothing_verbose_everything(tmp_path, capsys):
    assert cli.main(RUN + ["--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert 5 <= len(out) <= 40 and any(ln.startswith("wall_time_s") for ln in out), out
    assert any(ln.startswith("out ") and str(tmp_path / "a") in ln for ln in out), out
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert any(ln.split()[0] == "n_steps" and ln.split()[1] == str(summary["n_steps"]) for ln in out)
    assert cli.main(RUN + ["--out", str(tmp_path / "b"), "-q"]) == 0
    assert capsys.readouterr().out == "" and (tmp_path / "b" / "summary.json").is_file()
    assert cli.main(RUN + ["--out", str(tmp_path / "c"), "-v"]) == 0
    assert json.loads(capsys.readouterr().out)["n_steps"] == summary["n_steps"]
