"""The Docker image's recipe (issues: reliability and security, the Docker image; a package
that installs and runs anywhere).

No Docker engine runs here, so the Dockerfile is checked as text against what it must do,
and the commands it runs are run here: it installs the wheel it builds (non-editable), its
dependency layer is read from pyproject.toml alone, its CMD refuses a public bind without a
token, and its HEALTHCHECK command passes against a public-bound server that has one. The
wheel itself, installed and run outside the checkout, is tested in test_wheel_install.py.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import tomllib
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
    bases = [rest.split()[0] for rest in args_of("FROM")]
    assert all(re.fullmatch(r"python:3\.\d+-slim", b) for b in bases), bases
    (user,) = args_of("USER")
    assert user not in ("root", "0")
    created = [r for r in args_of("RUN") if "useradd" in r]
    assert created and user in created[0].split()
    uid = re.search(r"--uid (\d+)", created[0])
    assert uid and int(uid.group(1)) >= 1000
    words = [w for w, _ in DOCKERFILE]
    assert words.index("USER") > max(i for i, w in enumerate(words) if w == "RUN")
    assert words.index("USER") < words.index("CMD")


def stages() -> list[list[tuple[str, str]]]:
    out: list[list[tuple[str, str]]] = []
    for word, rest in DOCKERFILE:
        if word == "FROM":
            out.append([])
        out[-1].append((word, rest))
    return out


def test_the_image_installs_the_wheel_it_builds_not_the_source_tree():
    build, final = stages()
    assert build[0][1].endswith(" AS wheel")
    (wheel,) = [r for w, r in build if w == "RUN" and "pip wheel" in r]
    assert "-w /dist ." in wheel
    runs = [r for w, r in final if w == "RUN"]
    assert not any(" -e " in r or "--editable" in r for r in runs)
    (install,) = [r for r in runs if "snakebed-" in r]
    argv = shlex.split(install.split("&&")[0])
    assert argv[:4] == ["python", "-m", "pip", "install"] and argv[-1].endswith(".whl")
    copies = [r for w, r in final if w == "COPY"]
    assert "--from=wheel /dist/ /tmp/dist/" in copies
    assert not any(c.split()[0] in (".", "console", "planner") for c in copies)  # no source


def test_the_dependency_layer_comes_from_pyproject_alone_before_the_wheel():
    _, final = stages()
    steps = [(w, r) for w, r in final if w in ("COPY", "RUN")]
    first_copy = next(r for w, r in steps if w == "COPY")
    assert first_copy == "pyproject.toml /tmp/pyproject.toml"
    i_deps = next(i for i, (w, r) in enumerate(steps) if w == "RUN" and "requirements" in r)
    i_wheel = next(i for i, (w, r) in enumerate(steps) if w == "COPY" and "--from=wheel" in r)
    assert i_deps < i_wheel
    # Its command, run here, lists exactly the base dependencies of pyproject.toml.
    command = steps[i_deps][1].split(" > ")[0]
    argv = shlex.split(command.replace("/tmp/pyproject.toml", str(ROOT / "pyproject.toml")))
    out = subprocess.run([sys.executable, *argv[1:]], capture_output=True, text=True, check=True)
    with open(ROOT / "pyproject.toml", "rb") as f:
        declared = tomllib.load(f)["project"]["dependencies"]
    assert out.stdout.split() == declared


def test_the_build_context_leaves_out_what_the_image_does_not_need():
    ignored = {
        ln.strip()
        for ln in (ROOT / ".dockerignore").read_text().splitlines()
        if ln.strip() and not ln.startswith("#")
    }
    assert {".git", "tests", "benchmarks", "docs", "dist", "build", "**/__pycache__"} <= ignored
    copied = {
        src
        for w, r in DOCKERFILE
        if w == "COPY" and not r.startswith("--")
        for src in r.split()[:-1]
    }
    needed = {"pyproject.toml", "README.md", "LICENSE", "planner", "console"}
    assert needed <= copied
    assert not needed & ignored


def test_the_real_time_capabilities_are_documented():
    text = (ROOT / "Dockerfile").read_text()
    assert "--cap-add SYS_NICE" in text and "--ulimit rtprio=" in text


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
