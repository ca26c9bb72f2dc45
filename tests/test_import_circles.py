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


# What each package may import of ours: logs nothing, sitl logs, traffic_algos sitl and logs,
# autopilot_bridge those three; only the CLI (uavtraffic) sees them all.
ALLOWED = {"logs": set(), "sitl": {"logs"}, "traffic_algos": {"sitl", "logs"},
           "autopilot_bridge": {"traffic_algos", "sitl", "logs"}}


def test_packages_depend_one_way():
    wrong = sorted((m, i) for m, deps in import_circles.graph().items()
                   for i in deps if m.split(".")[0] in ALLOWED
                   and i.split(".")[0] != m.split(".")[0]
                   and i.split(".")[0] not in ALLOWED[m.split(".")[0]])
    assert wrong == []
