"""Tests of the codec package."""

# `default`'s schedule until the fourteenth session, when its syndromes came to trail the
# data: three rc slices leading the data by 12, 16 and 21 frames over a 140-frame spread
# interleaver. The lead-in and early decoding exist for leading offsets, and the tests of
# them (and of the rc decoder on a long leading window) run on it.
LEADING_RC = {"window": 140, "offsets": (12, 16, 21)}
