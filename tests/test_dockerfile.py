"""The Docker image's recipe (issue: reliability and security, the Docker image).

No Docker engine runs here, so the Dockerfile is checked as text against what it must do,
and the commands it runs are run here: its install step is the one CI runs, its CMD
refuses a public bind without a token, and its HEALTHCHECK command passes against a
public-bound server that has one.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

from _server import ServerProcess

ROOT = Path(__file__).resolve().parent.parent


def instructions(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) pairs, continuation lines joined, comments dropped."""
    out, buf = [], ""
    for line in text.splitlines():
        if not buf and (not line.strip() or line.lstrip().startswith("#")):
            continue
        buf += line.rstrip()
        if buf.endswith("\\"):
            buf = buf[:-1] + " "
            continue
        word, _, rest = buf.strip().partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    return out


DOCKERFILE = instructions((ROOT / "Dockerfile").read_text())


def args_of(word: str) -> list[str]:
    return [rest for w, rest in DOCKERFILE if w == word]


def exec_form(word: str) -> list[str]:
    (rest,) = args_of(word)
    return json.loads(rest)


def test_slim_python_base_and_a_non_root_user_that_runs_the_app():
    (base,) = args_of("FROM")
    assert re.fullmatch(r"python:3\.\d+-slim", base), base
    (user,) = args_of("USER")
    assert user not in ("root", "0")
    created = [r for r in args_of("RUN") if "useradd" in r]
    assert created and user in created[0].split()
    uid = re.search(r"--uid (\d+)", created[0])
    assert uid and int(uid.group(1)) >= 1000
    words = [w for w, _ in DOCKERFILE]
    assert words.index("USER") > max(i for i, w in enumerate(words) if w == "RUN")
    assert words.index("USER") < words.index("CMD")


def test_install_step_is_the_one_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text()
    ci_install = [ln for ln in ci.splitlines() if "pip install -e" in ln]
    assert ci_install == ['python -m pip install -e ".[test]"']
    (image_install,) = [r for r in args_of("RUN") if "pip install" in r]
    argv = shlex.split(image_install)
    assert argv[:4] == ["python", "-m", "pip", "install"]
    assert argv[-2:] == ["-e", "."]  # the same editable install of the repo, no test extra
    assert set(argv[4:-2]) <= {"--no-cache-dir"}


def test_the_command_is_a_public_bind_with_the_token_from_the_environment():
    assert exec_form("CMD") == ["python", "-m", "console", "--host", "0.0.0.0"]
    assert not any("CONSOLE_TOKEN" in rest for rest in args_of("ENV"))  # never baked in


def test_the_command_refuses_to_start_without_a_token():
    env = {k: v for k, v in os.environ.items() if k != "CONSOLE_TOKEN"}
    argv = [sys.executable, *exec_form("CMD")[1:]]
    run = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=60, cwd=ROOT)
    assert run.returncode == 2
    assert "refusing to bind non-loopback host '0.0.0.0'" in run.stderr


def test_the_healthcheck_passes_against_a_public_bound_server():
    (hc,) = args_of("HEALTHCHECK")
    assert re.search(r"--interval=\d+s", hc) and re.search(r"--timeout=\d+s", hc)
    command = hc[hc.index("CMD ") + 4 :]
    assert "http://127.0.0.1:8000/api/health" in command
    server = ServerProcess(service="fake", host="0.0.0.0", view_port=0)
    try:
        argv = shlex.split(command.replace(":8000/", f":{server.port}/"))
        assert argv[0] == "python"
        ok = subprocess.run([sys.executable, *argv[1:]], capture_output=True, timeout=30)
        assert ok.returncode == 0, ok.stderr
    finally:
        server.close()
    # and it fails when nothing answers (the check can fail)
    dead = subprocess.run([sys.executable, *argv[1:]], capture_output=True, timeout=30)
    assert dead.returncode != 0
