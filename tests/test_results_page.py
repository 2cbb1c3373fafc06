"""docs/results.md is what its result files say: every table is rendered from a file under
docs/results/ (``make docs``), and the page fails this test when a table and its file disagree."""

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


@pytest.fixture(scope="module")
def renderer():
    spec = importlib.util.spec_from_file_location(
        "render_results", ROOT / "docs" / "render_results.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("page", ["results", "performance"])
def test_the_page_is_what_its_files_render(renderer, page):
    template = (RESULTS / f"{page}.md.in").read_text()
    assert (ROOT / "docs" / f"{page}.md").read_text() == renderer.render(template), (
        f"docs/{page}.md differs from its result files: run make docs"
    )


def test_the_page_is_short_and_every_table_names_its_provenance(renderer):
    page = (ROOT / "docs" / "results.md").read_text().splitlines()
    assert len(page) <= 400
    template = (RESULTS / "results.md.in").read_text()
    assert "{{" in template and "{{" not in "\n".join(page)
    # a table is followed, after one blank line, by its command, commit and machine
    starts = [
        i for i, ln in enumerate(page) if ln.startswith("|") and not page[i - 1].startswith("|")
    ]
    assert len(starts) >= 10  # the page holds its tables (12 on 2026-12-25)
    for i in starts:
        end = i
        while end < len(page) and page[end].startswith("|"):
            end += 1
        note = page[end + 1]
        assert note.startswith("<sub>Command: `") and "commit" in note and "machine:" in note, i


def test_a_changed_number_in_a_file_changes_the_page(renderer, tmp_path):
    """The mutant: one cell of one file changed; the rendered page differs at that cell alone."""
    copy = tmp_path / "results"
    shutil.copytree(RESULTS, copy)
    template = (copy / "results.md.in").read_text()
    before = renderer.render(template, copy)
    doc = json.loads((copy / "study.json").read_text())
    row = doc["tables"]["main"]["rows"][0]
    assert row[0] == "arnp"
    row[2] = "9.99 ± 0.99"
    (copy / "study.json").write_text(json.dumps(doc))
    after = renderer.render(template, copy)
    changed = [
        (a, b) for a, b in zip(before.splitlines(), after.splitlines(), strict=True) if a != b
    ]
    assert len(changed) == 1 and "9.99 ± 0.99" in changed[0][1]


def test_a_gp_bench_number_comes_from_the_bench_output(renderer, tmp_path):
    copy = tmp_path / "results"
    shutil.copytree(RESULTS, copy)
    template = (copy / "results.md.in").read_text()
    doc = json.loads((copy / "gp_regression_s0.json").read_text())
    doc["results"]["anp"]["kernels"]["periodic"]["model"]["target_ll"] = -123.456
    (copy / "gp_regression_s0.json").write_text(json.dumps(doc))
    assert "-123.456" in renderer.render(template, copy)
    assert "-123.456" not in (ROOT / "docs" / "results.md").read_text()


def test_a_directive_naming_a_missing_table_is_refused(renderer, tmp_path):
    with pytest.raises(SystemExit, match="no table 'nope'"):
        renderer.render("{{table study nope}}\n", RESULTS)
    with pytest.raises(SystemExit, match="no such result file"):
        renderer.render("{{table missing main}}\n", tmp_path)


def test_the_step_table_compares_each_block_with_the_references_of_its_round():
    """``docs/summarise.py step``: each ratio pairs a block of ours with the reference's block
    of the same round (not the medians), and the goal is judged on the median of those."""
    spec = importlib.util.spec_from_file_location("summarise", ROOT / "docs" / "summarise.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = {"threads": 1, "block": 50, "compile_s": None, "ms": {
        "residual+ml4+torch": [40.0, 90.0, 40.0],  # rounds: 0.8, 0.8, 0.67
        "residual+ml1+torch": [30.0, 60.0, 30.0],  # 0.6, 0.53, 0.5: the medians' ratio is 0.5
        "reference+iwae4": [50.0, 112.5, 60.0],
    }}  # fmt: skip
    rows = {r[0].split(" / ")[0]: r for r in mod.step_tables(doc)["ratio"]["rows"]}
    assert rows["residual+ml4+torch"][1:] == ["0.80", "0.67-0.80", "<= 0.8", "met"]
    assert rows["residual+ml1+torch"][1:] == ["0.53", "0.50-0.60", "<= 0.5", "not met"]
