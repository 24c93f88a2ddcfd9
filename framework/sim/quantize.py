"""Uniform quantization of the numbers a message carries: ``b`` bits per number over a fixed range.

A message is a vector of numbers (a codec's latent ``z``, or the raw plan offsets of the oracle row).
On the radio each number takes ``bits`` bits: it is clipped to ``[-limit, limit]`` and rounded to the
centre of one of ``2**bits`` equal cells (a mid-rise quantizer, no level wasted on exactly zero).
Inside the range the round trip is within half a cell, ``limit / 2**bits``; outside it the value
is clipped to the outermost cell centre. ``bits=None`` means float32 on the wire (32 bits, no
rounding here).

The bandwidth of a link is then ``numbers × bits × transmissions per second``
(:func:`bits_per_second`), the x-axis of the benchmark's frontier (docs/results).

Example:
    >>> import torch
    >>> from swarmcast.sim.quantize import quantize, bits_per_second
    >>> quantize(torch.tensor([0.0, 0.3, -5.0]), bits=2, limit=1.0)
    tensor([ 0.2500,  0.2500, -0.7500])
    >>> bits_per_second(numbers=24, bits=8, rate_hz=5.0)
    960.0
"""

from __future__ import annotations

import torch

#: Bits per number of an unquantized (float32) message.
FLOAT_BITS = 32


def check_bits(bits: int | None, where: str = "bits") -> int | None:
    """``bits`` if it is ``None`` or an integer in 1..32, else a one-line ``ValueError`` naming ``where``."""
    if bits is None:
        return None
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= FLOAT_BITS:
        raise ValueError(f"{where} must be an integer number of bits per number in 1..{FLOAT_BITS} "
                         f"(or null for float32), got {bits!r}")
    return bits


def bits_per_number(budget: int, numbers: int, where: str = "bits_per_message") -> int:
    """Whole bits per number that fit a message budget of ``budget`` bits for ``numbers`` numbers.

    Refuses a budget below one bit per number, naming the smallest that works:

    >>> bits_per_number(200, 24)
    8
    >>> bits_per_number(20, 24)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: bits_per_message = 20 is too small ...: the smallest budget that works is 24 bits (1 bit per number)
    """
    if numbers < 1:
        raise ValueError(f"a message needs at least one number, got {numbers}")
    if budget < numbers:
        raise ValueError(f"{where} = {budget} is too small for a message of {numbers} numbers: the smallest "
                         f"budget that works is {numbers} bits (1 bit per number)")
    return min(budget // numbers, FLOAT_BITS)


def quantize(x: torch.Tensor, bits: int | None, limit: float) -> torch.Tensor:
    """``x`` (any shape) as the receiver decodes it after ``bits`` bits per number in ``[-limit, limit]``.

    ``bits=None`` returns ``x`` unchanged. The result has ``x``'s dtype and device and carries no
    gradient through the rounding (a straight-through copy is the caller's choice).
    """
    if bits is None:
        return x
    check_bits(bits)
    if not limit > 0:
        raise ValueError(f"quantize: limit must be > 0, got {limit}")
    levels = 2 ** bits
    step = 2.0 * limit / levels
    cell = torch.floor((x.clamp(-limit, limit) + limit) / step).clamp(0, levels - 1)
    return (-limit + (cell + 0.5) * step).to(x.dtype)


def bits_per_second(numbers: int, bits: int | None, rate_hz: float) -> float:
    """Bits per second on one directed link: ``numbers × bits × rate_hz`` (``bits=None`` = 32)."""
    return float(numbers * (FLOAT_BITS if bits is None else bits) * rate_hz)
