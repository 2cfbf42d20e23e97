"""Vectorised conversion of number cells held in a byte buffer, exactly as Python's ``float()``
and ``int()`` convert their text (the sweep readers' contract: the same value, bit for bit).

A cell is given by its start and end offsets in the buffer. :class:`Digits` turns cells of the
form ``[+-]digits[.digits]`` into values eight digits at a time (an 8-byte word of ASCII digits
is combined in three multiply-shift steps); which cells have that form the caller has
established. Any other cell is converted by :func:`cast`, numpy's bytes-to-number cast, which
applies Python's own rules (exponents, ``inf``, ``nan``, underscores, surrounding blanks)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Bytes = npt.NDArray[np.uint8]
Index = npt.NDArray[np.intp]
Mask = npt.NDArray[np.bool_]
Words = npt.NDArray[np.uint64]

#: Bytes of padding a buffer needs before its first cell: every cell ends a whole word in.
PAD = 8
#: At most this many digits on either side of a dot are taken.
WORD_DIGITS = 8
#: A float of at most 15 digits is an integer below 2**53 divided by a power of ten of at most
#: 10**8, both exact doubles: the one rounding of the division gives the correctly rounded
#: value, as float() does.
FLOAT_DIGITS = 15
_ZEROS = 0x3030303030303030  # eight ASCII '0'
#: For k = 0…8 characters ending a word: its upper k bytes, and ASCII '0' in the other bytes.
_KEEP = np.array([~((1 << (8 * (8 - k))) - 1) & (2**64 - 1) for k in range(9)],
                 dtype=np.uint64)
_FILL = ~_KEEP & np.uint64(_ZEROS)
_POW10_INT = np.array([10**k for k in range(WORD_DIGITS + 1)], dtype=np.uint64)
_POW10_FLOAT = np.array([float(10**k) for k in range(WORD_DIGITS + 1)])


def _swar(x: Words) -> Words:
    """The value of the 8 ASCII digits of each word, the first digit in the low byte: pairs,
    then fours, then all eight, every lane of a word at once."""
    x = x - np.uint64(_ZEROS)
    x = (x * np.uint64(10) + (x >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    x = (x * np.uint64(100) + (x >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    out: Words = (x * np.uint64(10000) + (x >> np.uint64(32))) & np.uint64(0xFFFFFFFF)
    return out


class Digits:
    """Digit words of one buffer (its first :data:`PAD` bytes padding)."""

    def __init__(self, data: bytes) -> None:
        # the 8 bytes ending at every offset, as one little-endian word (an unaligned view)
        self._words: Words = np.ndarray((len(data) - 7,), dtype="<u8", buffer=data,
                                        strides=(1,))

    def _word(self, end: Index) -> Words:
        out: Words = self._words[end - 8]
        return out

    def mantissa(self, dot: Index, end: Index, before: Index, after: Index) -> Words:
        """The integer the digits make, dot left out: ``before`` digits ending at ``dot`` and
        ``after`` digits ending at ``end`` (each 0…8)."""
        total = before + after
        one = total <= WORD_DIGITS
        t = np.minimum(total, WORD_DIGITS)
        # one word: the digits before the dot shifted down past those after it
        out = _swar(((self._word(dot) >> (8 * after).astype(np.uint64)) & (_KEEP[t] ^ _KEEP[after]))
                    | (self._word(end) & _KEEP[after]) | _FILL[t])
        two = np.flatnonzero(~one)  # 9 to 16 digits: a word for each side of the dot
        if two.size:
            b, a = before[two], after[two]
            out[two] = (_swar((self._word(dot[two]) & _KEEP[b]) | _FILL[b]) * _POW10_INT[a]
                        + _swar((self._word(end[two]) & _KEEP[a]) | _FILL[a]))
        return out

    def floats(self, negative: Mask, dot: Index, end: Index, before: Index, after: Index
               ) -> npt.NDArray[np.float64]:
        """Values of cells ``[-]digits[.digits]`` of at most :data:`FLOAT_DIGITS` digits."""
        value = self.mantissa(dot, end, before, after).astype(np.float64) / _POW10_FLOAT[after]
        out: npt.NDArray[np.float64] = np.where(negative, -value, value)
        return out

    def integers(self, negative: Mask, end: Index, digits: Index) -> npt.NDArray[np.int64]:
        """Values of cells ``[-]digits`` of at most :data:`WORD_DIGITS` digits."""
        whole = _swar((self._word(end) & _KEEP[digits]) | _FILL[digits]).astype(np.int64)
        out: npt.NDArray[np.int64] = np.where(negative, -whole, whole)
        return out


def cast(cells: Bytes, dtype: type[np.float64] | type[np.int64]) -> npt.NDArray[np.generic]:
    """Rows of a zero-padded byte matrix converted with numpy's cast (Python's rules); raises
    ValueError when any row is not a number."""
    width = cells.shape[1]
    out: npt.NDArray[np.generic] = np.ascontiguousarray(cells).view(f"S{width}").ravel(
    ).astype(dtype)
    return out
