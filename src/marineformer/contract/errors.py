"""Errors of the message contract."""

from __future__ import annotations

__all__ = ["CodecError"]


class CodecError(ValueError):
    """A message does not follow the contract (NaN, wrong size, wrong PointCloud2 layout).

    The message names the topic's field and what the contract expects, so the
    policy node can report it in a diagnostic and drop the message.
    """
