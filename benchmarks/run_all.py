"""Run every benchmark script in this folder, one after another: ``python benchmarks/run_all.py``.

Each script prints its own medians and its ratios against a baseline measured in the same
run; nothing else should run on the machine meanwhile (2 cores: timings are load-sensitive).
"""

import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ORDER = [
    "kinematics",
    "fsm",
    "ik",
    "psm",
    "obstacle_map",
    "fitting",
    "sensors",
    "bus",
    "runtime",
    "idle",
    "api",
    "auth",
    "view",
]


def main() -> int:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    failed = []
    for name in ORDER:
        script = HERE / f"bench_{name}.py"
        print(f"\n===== {script.name} =====", flush=True)
        if subprocess.run([sys.executable, str(script)], env=env).returncode != 0:
            failed.append(script.name)
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
