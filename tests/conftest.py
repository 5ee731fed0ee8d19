"""Shared test set-up: single-threaded BLAS (small matrices) and seeded hypothesis."""

import os
import tempfile

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# The audit trail of test servers (in process and subprocesses) goes to a scratch
# directory, not the user's ~/.local/state.
os.environ.setdefault("CONSOLE_STATE_DIR", tempfile.mkdtemp(prefix="snakebed-test-state-"))

from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None, max_examples=100)
settings.load_profile("default")


def _websocket_connect_on_base_url():
    """Starlette's ``TestClient.websocket_connect`` joins relative paths to
    ``ws://testserver`` whatever the client's ``base_url``; the app's Host check (loopback
    binds answer loopback names only) refuses that name. Join them to the client's own
    ``base_url`` instead, as its HTTP requests do."""
    from starlette.testclient import TestClient

    original = TestClient.websocket_connect

    def websocket_connect(self, url, *args, **kwargs):
        if "://" not in url:
            base = str(self.base_url).rstrip("/").replace("http", "ws", 1)
            url = base + ("" if url.startswith("/") else "/") + url
        return original(self, url, *args, **kwargs)

    TestClient.websocket_connect = websocket_connect


_websocket_connect_on_base_url()
