"""LDPC syndrome coding with side information (the paper's section 2.1).

``code``      parity-check construction and the typed :class:`LdpcCode`
``_kernels``  numba kernels: syndrome, belief propagation, OSD-0
"""

from .code import BP_METHODS, DecodeResult, LdpcCode, LdpcParams, Status

__all__ = ["BP_METHODS", "DecodeResult", "LdpcCode", "LdpcParams", "Status"]
