"""The tables in docs/ that come from data are the generating script's output as committed:
a shipped set or a profile field that changes without `python scripts/shipped_table.py
--write` fails here."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_generated_tables_match_their_script():
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "shipped_table.py"), "--check"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    text = (ROOT / "docs" / "experiments.md").read_text()
    assert text.count("<!-- shipped-table ") == 2      # the shipped sets and the second lineage
    assert "| `cv-2d-star` |" in text
    profiles = (ROOT / "docs" / "validation.md").read_text()
    assert "<!-- profile-table -->" in profiles and "| `runs.seeds` |  | 32 | 64 |" in profiles
    progress = (ROOT / "evolutions-paper" / "README.md").read_text()
    assert "<!-- progress-table evolutions-paper -->" in progress and "| cv-2d-star |" in progress
    tableii = (ROOT / "evolutions-tableii" / "README.md").read_text()     # constrained: v_eff
    assert "best-so-far v_eff" in tableii and "| fifo-2d-random-tableii |" in tableii


def test_a_stale_table_is_found(tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import shipped_table
    finally:
        sys.path.pop(0)
    doc = tmp_path / "x.md"
    doc.write_text("<!-- shipped-table traffic_algos/paramsets -->\n| stale |\n<!-- /shipped-table -->\n")
    monkeypatch.setattr(shipped_table, "DOCS", tmp_path)
    assert shipped_table.stale_docs() == [doc]
    doc.write_text(shipped_table.regenerate(doc.read_text()))
    assert shipped_table.stale_docs() == []
