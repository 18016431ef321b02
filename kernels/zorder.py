"""Z-order (Morton) keys and the block transition sort (Harada 2010).

The block transition sort generalises odd-even transposition sort to blocks:
the array is split into blocks of `block` elements; phase parity 0 sorts the
block pairs (0, 1), (2, 3), ..., parity 1 the pairs (1, 2), (3, 4), ... Pairs
of one phase are disjoint, so a caller may spread [pair_lo, pair_hi) ranges
over threads. Alternating phases converge to a full sort; a few phases per
step keep slowly changing data nearly sorted. The sort only serves memory
locality: nothing may rely on the keys being fully sorted.
"""

import numba
import numpy as np


@numba.njit(nogil=True, cache=True)
def spread_bits_16(value):
    """Spread the low 16 bits of value to the even bit positions (int -> int)."""
    v = value & 0xFFFF
    v = (v | (v << 8)) & 0x00FF00FF
    v = (v | (v << 4)) & 0x0F0F0F0F
    v = (v | (v << 2)) & 0x33333333
    v = (v | (v << 1)) & 0x55555555
    return v


#: spread_bits_16 of every byte: a key is four table look-ups (half the time of the bit
#: twiddling on the development machine).
_SPREAD_BYTE = np.array([spread_bits_16(v) for v in range(256)], dtype=np.uint32)


@numba.njit(nogil=True, cache=True)
def _morton_cell(coord, inv_cell):
    scaled = coord * inv_cell
    if not scaled >= 0.0:  # also catches NaN
        return 0
    if scaled >= 65535.0:
        return 0xFFFF
    return int(scaled)  # truncation is floor for scaled >= 0


@numba.njit(nogil=True, cache=True)
def morton_keys(pos, lo, hi, inv_cell, keys):
    """keys[i] = Morton key of disc i's cell, for i in lo..hi-1.

    pos (n, 2) float32/float64 positions relative to the box origin (length);
    inv_cell 1 / cell (1/length); keys (n,) uint32 output. Cell coordinates
    are floor(x * inv_cell) clamped to 0..65535; key = spread(cx) | spread(cy) << 1.
    """
    for i in range(lo, hi):
        cx = _morton_cell(pos[i, 0], inv_cell)
        cy = _morton_cell(pos[i, 1], inv_cell)
        sx = _SPREAD_BYTE[cx & 0xFF] | (_SPREAD_BYTE[cx >> 8] << 16)
        sy = _SPREAD_BYTE[cy & 0xFF] | (_SPREAD_BYTE[cy >> 8] << 16)
        keys[i] = sx | (sy << 1)


@numba.njit(nogil=True, cache=True)
def identity(perm, lo, hi):
    """perm[i] = i for i in lo..hi-1 (perm (n,) int32): the sort's starting payload."""
    for i in range(lo, hi):
        perm[i] = i


def n_pairs(n, block, parity):
    """Number of block pairs in a phase: pairs g with (2g + parity) * block < n.

    n elements, block size block >= 1, parity 0 or 1. The last pair may hold a
    single (possibly partial) block.
    """
    if block < 1:
        raise ValueError("block must be >= 1")
    n_blocks = -(-n // block)
    return max(0, (n_blocks - parity + 1) // 2)


@numba.njit(nogil=True, cache=True)
def block_transition_phase(keys, perm, block, parity, pair_lo, pair_hi):
    """One phase of the block transition sort on pairs pair_lo..pair_hi-1, in place.

    keys (n,) uint32 sort keys; perm (n,) int32/int64 payload moved with them
    (start it as np.arange(n) to read off the permutation). Pair g covers
    blocks 2g + parity and 2g + 1 + parity, i.e. elements
    [(2g + parity) * block, (2g + 2 + parity) * block) clipped to n, and is
    stably insertion-sorted by key (cheap when nearly sorted).
    """
    n = keys.shape[0]
    for g in range(pair_lo, pair_hi):
        begin = (2 * g + parity) * block
        if begin >= n:
            break
        end = min(begin + 2 * block, n)
        for a in range(begin + 1, end):
            key = keys[a]
            payload = perm[a]
            b = a - 1
            # Strict > keeps equal keys in their order (stable).
            while b >= begin and keys[b] > key:
                keys[b + 1] = keys[b]
                perm[b + 1] = perm[b]
                b -= 1
            keys[b + 1] = key
            perm[b + 1] = payload
