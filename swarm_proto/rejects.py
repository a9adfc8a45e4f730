"""Why a received message is refused: the reasons (:class:`Reject`), the error every check raises
(:class:`ProtocolError`), the per-process counter of refusals, and the array and index checks that the decoder and
the receivers (which know the expected shapes) share, so every refusal is counted the same way."""
from __future__ import annotations

import enum
import logging
import math
from collections import Counter

import numpy as np

log = logging.getLogger("swarm_proto.messages")


class Reject(str, enum.Enum):
    """Why a received message was dropped. Every value is counted per process and shown in its metrics."""

    TOO_LARGE = "too_large"            # payload above the size cap
    DECODE = "decode"                  # not msgpack, or not an envelope map
    SCHEMA_VERSION = "schema_version"  # sent by another protocol version
    MSG_TYPE = "msg_type"              # unknown type, or not the type this key carries
    RUN_ID = "run_id"                  # belongs to another run
    SENDER = "sender"                  # sender missing, or not the one the key names
    FIELD = "field"                    # body field missing, unexpected, or of the wrong type
    DTYPE = "dtype"                    # array dtype not allowed, or not the expected one
    SHAPE = "shape"                    # array bytes do not match its shape, or shape not the expected one
    NON_FINITE = "non_finite"          # NaN or Inf in a float field or array
    STALE = "stale"                    # an old episode, step or round
    FUTURE = "future"                  # an episode, step or round this receiver cannot be at yet (or the run has not)
    RANGE = "range"                    # a value outside what it can be (λ outside [0, λ_max], an unknown stat, ...)
    DUPLICATE = "duplicate"            # already received for this step or round
    NOT_NEIGHBOUR = "not_neighbour"    # parameters pushed by an agent that is not a round-k neighbour
    NORM = "norm"                      # parameters with an absurd norm (treated as a failed link)
    FAR = "far"                        # parameters too far from the receiver's own (--max-param-distance)
    TIMEOUT = "timeout"                # an awaited message did not come in time (counted, not a decode error)


class ProtocolError(Exception):
    def __init__(self, reason: Reject, detail: str = ""):
        super().__init__(f"{reason.value}: {detail}" if detail else reason.value)
        self.reason = reason
        self.detail = detail


class RejectCounter:
    """Counts rejections per reason and logs the first few of each, so a flood cannot flood the log."""

    def __init__(self, where: str, log_first: int = 5):
        self.where = where
        self.counts: Counter[str] = Counter()
        self._log_first = log_first

    def add(self, err: ProtocolError, key: str = "") -> None:
        self.counts[err.reason.value] += 1
        if self.counts[err.reason.value] <= self._log_first:
            log.warning("%s rejected a message on %s: %s", self.where, key or "?", err)

    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict[str, int]:
        return {f"rejected_{r.value}": self.counts.get(r.value, 0) for r in Reject}


def check_finite(arr: np.ndarray, name: str = "array") -> None:
    # NaN or Inf anywhere makes the sum of squares NaN or Inf: one BLAS pass over a large array, no temporary; only
    # an array whose sum of squares overflows (values beyond ~1e19 in float32) is checked element by element
    if arr.dtype.kind != "f" or not arr.size:
        return
    if arr.size <= 256:   # (a numpy call costs ~5 µs however small the array; an action or an observation is summed in Python)
        total = sum(arr.ravel().tolist())
    else:
        flat = arr.reshape(-1)
        with np.errstate(over="ignore", invalid="ignore"):
            total = float(np.dot(flat, flat))
    if not math.isfinite(total) and not np.isfinite(arr).all():
        raise ProtocolError(Reject.NON_FINITE, f"{name} holds NaN or Inf")


def check_shape(arr: np.ndarray, shape: tuple, name: str = "array", dtype: str = "<f4") -> None:
    if arr.dtype.str != dtype:
        raise ProtocolError(Reject.DTYPE, f"{name} is {arr.dtype.str}, expected {dtype}")
    if tuple(arr.shape) != tuple(shape):
        raise ProtocolError(Reject.SHAPE, f"{name} has shape {tuple(arr.shape)}, expected {tuple(shape)}")


def check_index(value: int, upper: int, name: str) -> None:
    if not 0 <= value < upper:
        raise ProtocolError(Reject.FIELD, f"{name} {value} outside [0, {upper})")
