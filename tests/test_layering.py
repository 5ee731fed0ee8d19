"""`planner` is pure math: importing any of its modules pulls in no server or plotting package.

Every module under planner/ is found with pkgutil at test time, so modules added later are
covered without editing this file. The imports run in a fresh interpreter so that packages
other tests imported do not hide a violation. A module that needs a plotting or server
package must import it inside the function that uses it.
"""

import subprocess
import sys

FORBIDDEN = (
    "fastapi",
    "viser",
    "uvicorn",
    "starlette",
    "websockets",
    "console",
    "matplotlib",
    "pydantic",
    "pydantic_settings",
    "httpx",
)

SCRIPT = """
import importlib, pkgutil, sys
import planner
forbidden = set(sys.argv[1:])
names = sorted(
    m.name for m in pkgutil.walk_packages(planner.__path__, "planner.")
    if m.name.rsplit(".", 1)[-1] != "__main__"
)
assert names, "no planner modules found"
bad = {}
for name in names:
    before = set(sys.modules)
    importlib.import_module(name)
    new = {m.split(".")[0] for m in set(sys.modules) - before} & forbidden
    if new:
        bad[name] = sorted(new)
print(len(names), "modules:", " ".join(names))
loaded = sorted({m.split(".")[0] for m in sys.modules} & forbidden)
assert not bad and not loaded, f"planner imports server/plotting packages: {bad or loaded}"
"""


def test_planner_imports_no_server_or_plotting_package():
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, *FORBIDDEN], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "planner.backbone" in proc.stdout and "planner.kinematics" in proc.stdout


RUNTIME_SCRIPT = """
import ast, pathlib, sys
root = pathlib.Path(sys.argv[1])
bad = []
for path in sorted(root.glob("*.py")):
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for n in names:
            if n.split(".")[:2] in (["console", x] for x in sys.argv[2:]):
                bad.append(f"{path.name}: {n}")
assert not bad, bad
print("ok")
"""


def test_runtime_imports_no_wire_model_and_no_edge():
    """console/runtime speaks domain commands: no console.protocol, api, view, control or
    headless import in any of its modules."""
    import console.runtime

    root = console.runtime.__path__[0]
    edges = ("protocol", "api", "view", "control", "headless", "client", "serve")
    proc = subprocess.run([sys.executable, "-c", RUNTIME_SCRIPT, root, *edges],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
