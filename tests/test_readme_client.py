"""The README's Python snippet, run as written against a live server: the lease is held
(heartbeats in the background) until the arm has reached the via point."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from _server import ServerProcess

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def readme_snippet() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    (snippet,) = [b for b in blocks if "ConsoleClient" in b]
    return snippet


def test_the_readme_snippet_moves_the_arm_to_its_via_point():
    snippet = readme_snippet()
    target = ast.literal_eval(re.search(r"add_via_points\(\[(\{.*?\})\]\)", snippet).group(1))
    server = ServerProcess(service="live", view_enabled=False, realtime=False)
    try:
        env = dict(os.environ, CONSOLE_URL=server.base_url, CONSOLE_TOKEN=server.token,
                   PYTHONPATH=str(ROOT))  # fmt: skip
        run = subprocess.run([sys.executable, "-c", snippet], capture_output=True, text=True,
                             env=env, timeout=120)  # fmt: skip
        assert run.returncode == 0, run.stderr
        end = ast.literal_eval(run.stdout.strip().splitlines()[-1])
        assert abs(end["x"] - target["x"]) < 0.01 and abs(end["y"] - target["y"]) < 0.01, end
        assert abs(end["theta"] - target["theta"]) < 0.02, end
        health = httpx.get(f"{server.base_url}/api/health", timeout=10).json()
        assert health["lease_holds"] == 0  # the lease was never lost on the way
        assert health["lease_held"] is False  # and it was given back
    finally:
        server.close()
