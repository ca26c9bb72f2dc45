"""No import circles among the project's modules (scripts/import_circles.py counts them,
function-level imports included)."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import import_circles  # noqa: E402

sys.path.pop(0)


def test_no_import_circles():
    assert import_circles.circles(import_circles.graph()) == []


def test_a_circle_is_found():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert import_circles.circles(g) == [["a", "b", "c"]]
