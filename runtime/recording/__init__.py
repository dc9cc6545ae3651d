"""Mission recordings as MCAP and the live view in Foxglove (docs/recording.md).

:class:`MissionRecorder` takes every record the runtime logs (:mod:`runtime.recording.recorder`),
:mod:`runtime.recording.topics` names what it writes, :mod:`runtime.recording.replay` is
``usv-replay``.
"""

from runtime.recording.recorder import MissionRecorder, RecordingError, parse_host_port

__all__ = ["MissionRecorder", "RecordingError", "parse_host_port"]
