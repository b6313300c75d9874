"""The measured numbers in README.md, docs/*.md and benchmarks/README.md: benchmarks/results.

Each ``<!-- BEGIN generated:NAME -->`` block must equal what ``benchmarks/make_tables.py`` writes
from the results files now: a retyped, edited or stale number fails here. Fix: run
``python benchmarks/make_tables.py`` and commit the rewritten documents.
"""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("make_tables",
                                               ROOT / "benchmarks" / "make_tables.py")
mt = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("make_tables", mt)  # dataclasses look the module up by name
_spec.loader.exec_module(mt)


@pytest.mark.parametrize("path", mt.DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_generated_blocks_are_current(path):
    text = path.read_text(encoding="utf-8")
    now = mt.blocks(mt.rewrite(text, path))
    for name, body in mt.blocks(text).items():
        assert body == now[name], (
            f"{path.relative_to(ROOT)}: generated block {name!r} differs from "
            "benchmarks/results/*; run python benchmarks/make_tables.py")


def test_every_generator_is_used_and_the_readme_has_its_table():
    used = {name for p in mt.DOCS for name in mt.blocks(p.read_text(encoding="utf-8"))}
    unused = set(mt.GENERATORS) - used
    assert not unused, f"generators used by no document: {unused}"
    assert "thesis-table" in mt.blocks((ROOT / "README.md").read_text(encoding="utf-8"))


def test_a_retyped_number_is_detected(tmp_path):
    doc = tmp_path / "doc.md"
    empty = "<!-- BEGIN generated:thesis-table -->\n<!-- END generated:thesis-table -->\n"
    good = mt.rewrite(empty, doc)
    assert "125.9" in good  # rear-32kmh 1-DOF thesis/stop peak |x| of the results file
    doc.write_text(good.replace("125.9", "125.8"), encoding="utf-8")
    assert mt.stale([doc]) == [f"{doc}: block thesis-table"]
    doc.write_text(good, encoding="utf-8")
    assert mt.stale([doc]) == []


def test_unknown_block_and_missing_column_name_the_file(tmp_path):
    doc = tmp_path / "doc.md"
    with pytest.raises(KeyError, match="unknown generated block 'nope'"):
        mt.rewrite("<!-- BEGIN generated:nope -->\n<!-- END generated:nope -->\n", doc)
    with pytest.raises(LookupError, match="simulate.md"):
        mt.table("simulate.md", columns=("no such column",))
