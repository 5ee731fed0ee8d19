"""Files shipped inside the package (scenarios, the landing page), found with
:mod:`importlib.resources`, so an installed wheel finds them wherever it is run from.

``package_dir("scenarios")`` is a real directory: the package's own folder for a normal
install, or, when the package is imported from a zip archive, a copy extracted once into a
temporary folder that is removed at exit. A folder missing from the install raises
:class:`PackageDataError` with a message saying how to repair it.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from functools import cache
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

#: The package whose data folders these are.
PACKAGE = "console"
#: What a user runs to repair an install that lost its data files.
REINSTALL_HINT = "reinstall the package (pip install --force-reinstall snakebed)"


class PackageDataError(RuntimeError):
    """A data folder or file the package ships is missing or unreadable."""


class MissingExtraError(ImportError):
    """A feature needs an optional dependency group (an *extra*) that is not installed."""

    def __init__(self, extra: str, what: str) -> None:
        super().__init__(
            f"{what}, from the {extra!r} extra: pip install 'snakebed[{extra}]' "
            f"(or, in a checkout, pip install -e '.[{extra}]')"
        )
        self.extra = extra


def _copy_tree(src: Traversable, dst: Path) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for item in src.iterdir():
        if item.is_dir():
            _copy_tree(item, dst / item.name)
        else:
            (dst / item.name).write_bytes(item.read_bytes())


@cache
def package_dir(name: str) -> Path:
    """The directory ``console/<name>`` of the installed package, as a filesystem path.

    Raises
    ------
    PackageDataError
        The folder is not in the installed package.
    """
    res = files(PACKAGE) / name
    if not res.is_dir():
        raise PackageDataError(
            f"the package's data folder {PACKAGE}/{name} is missing from the installed "
            f"package: {REINSTALL_HINT}"
        )
    if isinstance(res, Path):
        return res
    tmp = Path(tempfile.mkdtemp(prefix=f"snakebed-{name}-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    _copy_tree(res, tmp / name)
    return tmp / name


def read_text(folder: str, name: str) -> str:
    """The text of a shipped file ``console/<folder>/<name>`` (UTF-8).

    Raises
    ------
    PackageDataError
        The file is missing or unreadable.
    """
    path = package_dir(folder) / name
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PackageDataError(
            f"cannot read the package file {PACKAGE}/{folder}/{name} ({exc.strerror}): "
            f"{REINSTALL_HINT}"
        ) from None
