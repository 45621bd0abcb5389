"""Every generated table in README.md, BENCHMARKS.md and docs/ is what its committed artefact gives."""

from pathlib import Path

import pytest

from graspnet_affordance.tables import BLOCK, TABLES, marked_files, render, sync

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("path", marked_files(ROOT), ids=lambda p: p.name)
def test_a_generated_table_is_its_artefacts(path):
    assert sync(path, ROOT, write=False) == [], f"{path}: run python -m graspnet_affordance.tables --write"


def test_every_table_renders_and_the_markers_name_known_tables(tmp_path):
    for name in TABLES:
        assert render(name, ROOT).startswith("| ")
    for path in marked_files(ROOT):
        assert all(m["name"] in TABLES for m in BLOCK.finditer(path.read_text())), path


def test_a_stale_table_is_found_and_rewritten(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("text\n<!-- table: scale -->\n| typed by hand |\n<!-- end table -->\nmore\n")
    assert sync(doc, ROOT, write=False) == ["scale"]
    assert sync(doc, ROOT, write=True) == ["scale"] and sync(doc, ROOT, write=False) == []
    assert doc.read_text().startswith("text\n<!-- table: scale -->\n| objects |") and doc.read_text().endswith("more\n")
