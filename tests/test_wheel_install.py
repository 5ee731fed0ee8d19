"""The package as a new user gets it: the wheel, installed non-editable, run from elsewhere.

The wheel is built from the checkout, installed with ``--no-deps`` (by this interpreter's
pip) into a fresh virtual environment that sees this interpreter's packages (the
dependencies are already there), and then run from a folder outside the checkout with no
``PYTHONPATH``: a shipped scenario runs by name, and the server serves the landing page,
its stylesheet and the scenario list.
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.request
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 60.0


def _git_files(folder: str, *options: str) -> set[str]:
    out = subprocess.run(
        ["git", "ls-files", *options, folder], cwd=ROOT, capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    return set(out.stdout.split())


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(wheel path, venv python, a folder outside the checkout, environment)."""
    base = tmp_path_factory.mktemp("wheel")
    source = base / "source"  # the checkout's files only: no stale build/ folder counts
    for name in _git_files(".", "--cached", "--others", "--exclude-standard"):
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(base / "dist"),
         str(source)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    (wheel,) = (base / "dist").glob("snakebed-*.whl")
    venv = base / "venv"
    # Without a pip of its own (ensurepip costs seconds): this interpreter's pip installs
    # the wheel into it (``pip --python``).
    subprocess.run(
        [sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)],
        check=True, timeout=120,
    )  # fmt: skip
    python = venv / "bin" / "python"
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps",
         "--force-reinstall", str(wheel)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "CONSOLE_TOKEN")}
    env.update(OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    return wheel, python, elsewhere, env


def _run(installed, *argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    _, python, cwd, env = installed
    exe = str(python.parent / argv[0]) if argv[0] == "snakebed" else str(python)
    args = list(argv[1:]) if argv[0] == "snakebed" else list(argv)
    return subprocess.run(
        [exe, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_the_wheel_holds_the_scenarios_and_the_landing_page(installed):
    wheel = installed[0]
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in ("console/scenarios", "console/static"):
        tracked = _git_files(folder)
        assert tracked, folder
        assert tracked <= names, sorted(tracked - names)


def test_the_installed_package_is_the_wheel_not_the_checkout(installed):
    out = _run(
        installed, "-c", "import console, planner; print(console.__file__, planner.__file__)"
    )
    assert out.returncode == 0, out.stderr
    venv = installed[1].parent.parent
    for path in out.stdout.split():
        assert Path(path).is_relative_to(venv), path


def test_the_snakebed_command_is_installed(installed):
    out = _run(installed, "snakebed", "--version")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "snakebed 0.1.0"
    assert "run" in _run(installed, "snakebed", "--help").stdout


def test_a_shipped_scenario_runs_by_name_from_another_folder(installed):
    out = _run(installed, "-m", "console", "run", "section5", "--duration", "0.2")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("scenario section5: 0.2 s simulated")


def test_the_server_serves_the_landing_page_and_the_scenarios(installed):
    _, python, cwd, env = installed
    env = dict(
        env, CONSOLE_TOKEN="wheel-test-token-0123", CONSOLE_REALTIME="false", CONSOLE_VIEW_PORT="0"
    )
    proc = subprocess.Popen(
        [str(python), "-m", "console", "--port", "0", "--line-port", "0", "--view-port", "0",
         "--scenario", "section5"],
        cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()
    seen: list[str] = []

    def pump() -> None:
        for line in proc.stdout:
            seen.append(line)
            lines.put(line)

    threading.Thread(target=pump, daemon=True).start()
    try:
        port = browser = None
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline and (port is None or browser is None):
            try:
                line = lines.get(timeout=0.2)
            except queue.Empty:
                if proc.poll() is not None:
                    break
                continue
            if m := re.match(r"API docs\s+http://[\d.]+:(\d+)/docs", line):
                port = int(m.group(1))
            if line.startswith("browser "):
                browser = line
        assert port is not None and browser is not None, "".join(seen)
        base = f"http://127.0.0.1:{port}"

        def get(path: str):
            return urllib.request.urlopen(base + path, timeout=10)

        landing = get("/").read().decode()
        assert "<html" in landing.lower() and "/static/console.css" in landing
        assert get("/static/index.html").status == 200
        assert get("/static/console.css").read().strip()
        names = json.loads(get("/api/scenarios").read())["names"]
        assert {"section5", "fsm_fig3", "fsm_fig4", "psm_fig7"} <= set(names)
        view = get("/console/")  # the browser view, served behind the API
        assert view.status == 200 and "html" in view.headers.get("content-type", "")
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=15)
