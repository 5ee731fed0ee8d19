"""MCAP recordings of runs: what Foxglove draws and plots, and what makes replay exact.

* :mod:`console.recording.scene` maps a fast cycle's
  :class:`~console.runtime.publisher.Frame` to Foxglove's well-known ``SceneUpdate`` and
  ``FrameTransforms`` messages (protobuf) and to a numeric ``metrics`` record (JSON);
* :mod:`console.recording.mcap_io` writes and reads the MCAP file (channels, chunking,
  the checked header, cut files), through :mod:`console.recording.mcap_writer` (chunks
  compressed and written by a thread of their own);
* :mod:`console.recording.live` records the live console from the control process's
  frame hook on a writer thread of its own;
* :mod:`console.recording.foxglove_bridge` serves the scene, tf and metrics channels live
  over Foxglove's websocket protocol (``foxglove-sdk``, ``--foxglove``).

These need the ``recording`` extra (``mcap``, ``foxglove-schemas-protobuf``, and for the
live server ``foxglove-sdk``); importing any of them without it raises
:class:`~console.resources.MissingExtraError` saying so.
"""

from __future__ import annotations

from console.resources import MissingExtraError


def require_extra() -> None:
    """Raise :class:`MissingExtraError` unless the ``recording`` extra is installed."""
    try:
        import foxglove_schemas_protobuf  # noqa: F401
        import mcap  # noqa: F401
    except ModuleNotFoundError as exc:  # pragma: no cover - depends on the install
        raise MissingExtraError("recording", f"MCAP recordings need {exc.name}") from None
