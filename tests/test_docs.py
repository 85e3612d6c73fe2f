"""The README is the front door and the docs state what is true now: the README stays small and
gives the three commands, every link leads somewhere, options.md is the schema's, and every
results table is copied from the results file it names, with the command that made it."""

import re
from pathlib import Path

import pytest

from challencap_blender.core.pipeline.options import options_markdown
from scripts.bench.harness import refresh_tables, results_tables

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]
#: the pages whose every table is a benchmark result
RESULT_PAGES = [README, ROOT / "docs" / "benchmarks.md"]


def test_the_readme_is_the_front_door():
    text = README.read_text()
    assert len(text.encode()) <= 12 * 1024, f"README.md is {len(text.encode())} bytes"
    assert "scripts/setup.sh" in text and ".venv/bin/python -m pytest" in text
    assert ".venv/bin/python -m challencap_blender capture --demo" in text
    for page in ("install", "panel", "cli", "options", "batch", "formats", "retargeting", "training",
                 "how-it-works", "benchmarks", "limitations", "development"):  # fmt: skip
        assert f"docs/{page}.md" in text and (ROOT / "docs" / f"{page}.md").is_file(), page


def test_the_ci_runs_the_readmes_test_command():
    assert ".venv/bin/python -m pytest" in (ROOT / ".ci" / "run").read_text()


def _anchors(page: Path) -> set[str]:
    """The heading anchors of a markdown page, as GitHub makes them."""
    heads = re.findall(r"^#+ (.+)$", page.read_text(), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in heads}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_leads_to_a_file_and_heading(page):
    for target, anchor in re.findall(r"\]\(([^)#\s]*)(?:#([^)\s]*))?\)", page.read_text()):
        if "://" in target:
            continue
        linked = page.parent / target if target else page
        assert linked.exists(), f"{page.name}: {target}"
        if anchor and linked.suffix == ".md":
            assert anchor in _anchors(linked), f"{page.name}: {target}#{anchor}"


def test_options_md_is_the_schemas():
    assert (ROOT / "docs" / "options.md").read_text() == options_markdown(), (
        "docs/options.md is stale: run .venv/bin/python -m scripts.options_doc"
    )


@pytest.mark.parametrize("page", RESULT_PAGES, ids=lambda p: p.name)
def test_results_tables_are_copied_from_the_results_file_they_name(page):
    tables = results_tables(page.read_text())
    assert tables, f"{page.name} shows no results table"
    for path, _index, command, _ in tables:
        assert (ROOT / path).is_file(), f"{page.name}: {path} is not in the repository"
        assert f"`{path}`" in command and "python -m scripts.bench." in command, (page.name, command)
    assert page.read_text() == refresh_tables(page), (
        f"{page.name}: a results table differs from its results file "
        f"(.venv/bin/python -m scripts.bench.harness {page.relative_to(ROOT)})"
    )


@pytest.mark.parametrize("page", RESULT_PAGES, ids=lambda p: p.name)
def test_every_table_on_a_results_page_is_a_copied_result(page):
    lines = page.read_text().splitlines()
    starts = [
        i for i, line in enumerate(lines) if line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|"))
    ]
    copied = {t[3].splitlines()[0] for t in results_tables(page.read_text())}
    catalogue = {"| benchmark | what it measures | takes |"}  # the list of benchmarks, not a result
    hand_typed = [lines[i] for i in starts if lines[i] not in copied | catalogue]
    assert not hand_typed, f"{page.name}: tables that name no results file: {hand_typed}"
