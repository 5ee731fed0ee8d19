"""Everything that runs: operator server, browser view, client, runtime loops, emulated testbed."""

#: The version of the source tree; an installed package reports its distribution's
#: (``snakebed --version``), which pyproject.toml sets to this same number.
__version__ = "0.1.0"
