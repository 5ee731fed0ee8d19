"""Headless runs: scenario files (an edge: their events use the API's wire schema), runs on
the virtual clock with a summary, recordings and their replay, and sweeps of many runs
(``sweep*.py``: spec, scenes, execution on a pool or Ray, result tables)."""
