"""benchmarks/report.py: how benchmark scripts write their sections of docs/results.md."""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def report():
    spec = importlib.util.spec_from_file_location("gs4_benchmark_report", ROOT / "benchmarks" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sections_are_appended_then_replaced_in_place(report, tmp_path):
    path = tmp_path / "results.md"
    report.update_section("render", "first", "python benchmarks/render.py", title="Rasteriser", path=path)
    report.update_section("tracking", "| a |\n| --- |\n| 1 |", "python benchmarks/tracking.py", path=path)
    report.update_section("render", "second \\1 $x", "python benchmarks/render.py --reps 1", title="Rasteriser", path=path)
    text = path.read_text()
    assert text.startswith("# Results")
    assert text.count("<!-- BEGIN render -->") == 1 and text.count("<!-- END render -->") == 1
    assert "first" not in text and "second \\1 $x" in text  # replacement text is taken literally
    assert text.index("BEGIN render") < text.index("BEGIN tracking")  # replaced where it was
    assert "Command: `python benchmarks/render.py --reps 1`" in text
    assert "| 1 |" in text and "## Rasteriser" in text and "## tracking" in text
    assert "torch thread" in text and "cores" in text


def test_a_bad_section_name_is_refused(report, tmp_path):
    with pytest.raises(ValueError, match="section name"):
        report.update_section("Bad Name", "x", "cmd", path=tmp_path / "r.md")


def test_section_names_from_parts(report):
    assert report.section_name("slam", "640x480", "", "gs4_5iters", "tracker.edge_search=inline") == "slam-640x480-gs4_5iters-tracker.edge_search_inline"


def test_the_command_shown_leaves_out_where_the_report_went(report):
    script = str(ROOT / "benchmarks" / "slam.py")
    assert report.command_line([script, "--frames", "3", "--report", "/tmp/r.md"]) == "python benchmarks/slam.py --frames 3"
    assert report.command_line([script, "--report", "--frames", "3"]) == "python benchmarks/slam.py --frames 3"
    assert report.command_line([script, "--report=/tmp/r.md", "--set", "a=b c"]) == "python benchmarks/slam.py --set 'a=b c'"


def test_printed_tables_stay_tables_and_the_rest_is_fenced(report):
    md = report.text_to_markdown("line one\n\n| a | b |\n| --- | --- |\n| 1 | 2 |\nafter\n")
    assert md == "```text\nline one\n```\n\n| a | b |\n| --- | --- |\n| 1 | 2 |\n\n```text\nafter\n```\n"


def test_capture_writes_what_was_printed_only_when_asked(report, tmp_path, capsys):
    path = tmp_path / "results.md"
    rep = report.Capture(path, "metrics_io", title="Metrics and I/O", command="python benchmarks/metrics_io.py")
    print("write_ply 20000: 0.040 s")
    rep.write()
    assert "write_ply 20000: 0.040 s" in capsys.readouterr().out  # still printed
    assert "```text\nwrite_ply 20000: 0.040 s\n```" in path.read_text()

    before = sys.stdout
    rep = report.Capture(None, "metrics_io")  # no --report: prints only, copies nothing
    assert sys.stdout is before
    rep.write()
    assert sys.stdout is before and path.read_text().count("BEGIN metrics_io") == 1
