"""MCAP recording of runs: topic names and schemas, the recorder, and the reader that salvages damaged files.

Imports only ``asvops.errors`` (and numpy, mcap) from the rest of the package; logs with ``logging``.
"""

from asvops.recording import topics
from asvops.recording.reader import Recording, open_recording
from asvops.recording.writer import DEFAULT_QUEUE_SIZE, Recorder, open_in_log_dir, run_file_name

__all__ = ["DEFAULT_QUEUE_SIZE", "Recorder", "Recording", "open_in_log_dir", "open_recording", "run_file_name",
           "topics"]
