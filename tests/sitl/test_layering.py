"""sitl sits below flight: no module of sitl imports flight, so flight can use sitl's model
and PX4's conventions without a cycle (and sitl stays usable without the flight stack)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SITL = Path(__file__).resolve().parents[2] / "sitl"


def flight_imports(path: Path) -> list[str]:
    """Each ``import flight...`` / ``from flight... import`` in a file, lazy ones included."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module is not None:
            names = [node.module]
        else:
            continue
        found += [f"{path.name}:{node.lineno} {n}" for n in names if n.split(".")[0] == "flight"]
    return found


def test_no_module_of_sitl_imports_flight() -> None:
    modules = sorted(SITL.rglob("*.py"))
    assert len(modules) > 5, modules  # the walk found the package
    offending = [hit for m in modules for hit in flight_imports(m)]
    assert offending == [], f"sitl must not import flight (sitl sits below it): {offending}"


def test_the_check_sees_lazy_imports(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text(
        "def f():\n    from flight.scenario import load_scenario\n    import flight\n"
        "import flightless\n"
    )
    assert flight_imports(module) == ["m.py:2 flight.scenario", "m.py:3 flight"]


def test_importing_all_of_sitl_loads_no_flight_module() -> None:
    names = ["sitl." + m.stem for m in SITL.glob("*.py") if m.stem != "__init__"]
    code = (
        "import importlib, sys\n"
        f"for name in {names!r}: importlib.import_module(name)\n"
        "print(sorted(m for m in sys.modules if m == 'flight' or m.startswith('flight.')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=SITL.parent,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert out.stdout.strip() == "[]", out.stdout
