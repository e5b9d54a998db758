"""Dependencies run one way (env ← expert ← agent), and the model loads no simulator."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
#: Package → the first-party packages it must not import.
FORBIDDEN = {"nmr_env": {"expert", "nmr_agent"}, "expert": {"nmr_agent"}}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_lower_packages_do_not_import_higher_ones(package):
    bad = {
        str(p.relative_to(ROOT)): _imports(p) & FORBIDDEN[package]
        for p in (ROOT / package).rglob("*.py")
    }
    assert not {k: v for k, v in bad.items() if v}


@pytest.mark.parametrize(
    "module", ["nmr_agent.model", "nmr_agent.model.networks", "nmr_env.bezier", "nmr_env.camera"]
)
@pytest.mark.slow
def test_the_model_and_the_geometry_load_no_simulator(module):
    code = (
        f"import sys, {module}; import nmr_agent.model as m; m.build_model; "
        "loaded = [k for k in ('pybullet', 'highway_env') if k in sys.modules]; "
        "assert not loaded, loaded"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


#: The size bounds of the house (docstrings included), and the one module excepted from them.
MAX_FUNCTION_LINES, MAX_MODULE_LINES = 60, 450
SIZE_EXEMPT = {"nmr_agent/cli.py"}  # the CLI, while each command stays thin
#: What the benchmark may read of an agent: the :class:`nmr_env.agent.Agent` protocol.
AGENT_PROTOCOL = {"act", "reset", "explain", "privileged", "needs_images"}


def _sources():
    for package in ("nmr_env", "expert", "nmr_agent"):
        yield from sorted((ROOT / package).rglob("*.py"))


def test_no_function_over_60_lines_and_no_module_over_450():
    long_functions, long_modules = [], []
    for path in _sources():
        name = str(path.relative_to(ROOT))
        text = path.read_text()
        if name not in SIZE_EXEMPT and len(text.splitlines()) > MAX_MODULE_LINES:
            long_modules.append(name)
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                    long_functions.append(f"{name}:{node.name}")
    assert long_functions == [] and long_modules == []


def test_nothing_outside_the_driving_stack_reads_an_agent_beyond_its_protocol():
    bad = []
    for path in _sources():
        if path.parent.name == "driving":
            continue  # the driving stack itself
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", "") in (
                "getattr",
                "hasattr",
            ):
                target = node.args[0] if node.args else None
                if isinstance(target, ast.Name) and "agent" in target.id:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} {ast.unparse(node)}")
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                owner = node.value.id
                is_agent = owner == "agent" or owner.endswith("_agent") or owner == "learner"
                if is_agent and node.attr not in AGENT_PROTOCOL:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} {ast.unparse(node)}")
    assert bad == []
