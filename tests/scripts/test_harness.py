"""The benchmarks' shared harness (scripts/bench/harness.py): tables, their JSON record, and
the parsing of a printed markdown report."""

import json

import pytest

from scripts.bench.harness import Results, Table, parse_markdown


def test_a_table_prints_markdown_with_its_title():
    t = Table("Speed", ["stage", "ms/frame"], {"ms/frame": ".2f"})
    t.add("fit", 5.678)
    t.add("refine", None)
    assert t.markdown().splitlines() == [
        "Speed",
        "",
        "| stage | ms/frame |",
        "|---|---:|",
        "| fit | 5.68 |",
        "| refine | - |",
    ]
    with pytest.raises(ValueError, match="2 columns"):
        t.add("only one value")


def test_results_are_written_with_commit_machine_arguments_and_rows(tmp_path):
    r = Results("demo", {"frames": "0:10"})
    r.table("t", ["a", "b"]).add("x", 1.5)
    r.note("a line")
    record = json.loads(r.write(tmp_path).read_text())
    assert record["benchmark"] == "demo" and record["arguments"] == {"frames": "0:10"}
    assert record["machine"]["cores"] >= 1 and record["machine"]["cpu"]
    assert record["commit"] and record["date"] and record["command"].startswith("python -m scripts.bench.demo")
    assert record["tables"] == [{"title": "t", "columns": ["a", "b"], "formats": {}, "rows": [["x", 1.5]]}]
    assert record["notes"] == ["a line"]


def test_a_printed_report_parses_back_into_tables():
    text = (
        "header line\n\nMean over views:\n| method | MPJPE (mm) | change |\n|---|---:|---:|\n"
        "| ours | 74.5 | +3% |\n| peer | - | 12 |\n\nafter\n"
    )
    r = parse_markdown("x", text)
    (t,) = r.tables
    assert t.title == "Mean over views:" and t.columns == ["method", "MPJPE (mm)", "change"]
    assert t.rows == [["ours", 74.5, 3], ["peer", None, 12]]
    assert r.notes == ["header line", "after"]
