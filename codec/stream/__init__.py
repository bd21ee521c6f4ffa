"""The stream codec both nodes and the simulator drive: config, encoder, decoder."""

from .config import PRESETS, StreamConfig, preset
from .decoder import OutputFrame, StreamDecoder
from .encoder import StreamEncoder
from .keys import JointStatus, KeyLayout

__all__ = [
    "PRESETS",
    "JointStatus",
    "KeyLayout",
    "OutputFrame",
    "StreamConfig",
    "StreamDecoder",
    "StreamEncoder",
    "preset",
]
