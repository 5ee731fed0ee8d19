"""Shared test set-up: single-threaded BLAS (small matrices) and seeded hypothesis."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None, max_examples=100)
settings.load_profile("default")
