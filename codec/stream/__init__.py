"""The stream codec both nodes and the simulator drive: config, encoder, decoder and the
receive session around the decoder."""

from .config import PRESETS, StreamConfig, preset
from .decoder import OutputFrame, StreamDecoder
from .encoder import StreamEncoder
from .keys import JointStatus, KeyLayout
from .receiver import ReceiverStats, StreamReceiver, Take, TakeStats

__all__ = [
    "PRESETS",
    "JointStatus",
    "KeyLayout",
    "OutputFrame",
    "ReceiverStats",
    "StreamConfig",
    "StreamDecoder",
    "StreamEncoder",
    "StreamReceiver",
    "Take",
    "TakeStats",
    "preset",
]
