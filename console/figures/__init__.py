"""Figures that reproduce the paper's results, written as PNG files.

``python -m console figures [--out DIR]`` writes every figure; each module here holds one
group (FSM Figs. 3-4, PSM Figs. 5-7) and exposes ``write_*_figures(out_dir) -> list[Path]``.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from console.resources import MissingExtraError

try:
    import matplotlib
except ModuleNotFoundError as exc:  # pragma: no cover - depends on the install
    if exc.name != "matplotlib":
        raise
    raise MissingExtraError("plots", "figures and plots need matplotlib") from None

matplotlib.use("Agg")

GROUPS = (
    ("console.figures.fsm_figures", "write_fsm_figures"),
    ("console.figures.psm_figures", "write_psm_figures"),
    ("console.figures.vgt_figures", "write_vgt_figures"),
)


def write_all(out_dir: Path) -> list[Path]:
    """Write every figure group into ``out_dir`` (created if missing); return the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for module, func in GROUPS:
        paths.extend(getattr(importlib.import_module(module), func)(out_dir))
    return paths
