"""The layout keeps the architecture: dependency direction, no import cycles, one owner
each of zenoh and libsumo (docs/design.md §2)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OURS = ("comms", "agents", "itc", "sim", "logs")
# Who may import whom (top-level packages).
MAY_IMPORT = {"comms": {"comms"}, "agents": {"agents", "comms"}, "itc": {"itc", "comms"},
              "logs": {"logs", "comms"}, "sim": set(OURS)}


def _imports() -> dict[str, set[str]]:
    """Module -> the modules of ours it imports (wherever in the file)."""
    out: dict[str, set[str]] = {}
    for package in OURS:
        for path in (ROOT / package).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(
                ".__init__")
            deps: set[str] = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module:
                    deps.add(node.module)
                elif isinstance(node, ast.Import):
                    deps |= {a.name for a in node.names}
            out[name] = deps
    return out


IMPORTS = _imports()


def test_packages_depend_only_in_the_designed_direction() -> None:
    wrong = [(m, d) for m, deps in IMPORTS.items() for d in deps
             if d.split(".")[0] in OURS and d.split(".")[0] not in MAY_IMPORT[m.split(".")[0]]]
    assert wrong == []


def test_no_import_cycles() -> None:
    ours = {m: {d for d in deps if d in IMPORTS} for m, deps in IMPORTS.items()}
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(ours[m]):
            assert state.get(d) != 1, f"import cycle: {' -> '.join([*path, d])}"
            if d not in state:
                visit(d, [*path, d])
        state[m] = 2

    for module in sorted(ours):
        if module not in state:
            visit(module, [module])


def test_zenoh_and_libsumo_each_have_one_owner() -> None:
    assert {m for m, deps in IMPORTS.items() if "zenoh" in deps} == {"comms.zenoh_transport"}
    assert {m for m, deps in IMPORTS.items() if "libsumo" in deps} == {"sim.sumo.driver"}


def test_a_host_process_does_not_load_the_fault_models() -> None:
    """A host process imports what its agents need (attackers' targets included), not
    comms.faults and its scipy: seconds of start-up under load, in which a run's first
    tick waits (and garbage on its keys went uncounted, tests/sim/test_faults.py)."""
    import subprocess
    import sys

    code = ("import sys, sim.pipeline.hostproc; "
            "print(sorted(m for m in ('scipy', 'comms.faults') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "[]"
