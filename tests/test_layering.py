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
def test_the_model_and_the_geometry_load_no_simulator(module):
    code = (
        f"import sys, {module}; import nmr_agent.model as m; m.build_model; "
        "loaded = [k for k in ('pybullet', 'highway_env') if k in sys.modules]; "
        "assert not loaded, loaded"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
