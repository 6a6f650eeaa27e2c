"""Stateless hash noise for procedural textures.

Textures must look the same every time a surface point is seen (from any frame, in
any worker process), so they are pure functions of integer lattice coordinates and
a seed instead of draws from a random generator.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

_PRIMES = (np.uint32(0x8DA6B343), np.uint32(0xD8163841), np.uint32(0xCB1AB31F))
_DX, _DY = (np.array([0, 1, 0, 1]), np.array([0, 0, 1, 1]))


def _u32(a: ArrayLike) -> NDArray[np.uint32]:
    a = np.atleast_1d(a)
    return a.astype(np.uint32) if a.dtype.kind in "iu" else a.astype(np.int64).astype(np.uint32)


def _avalanche(h: NDArray[np.uint32]) -> NDArray[np.uint32]:
    h ^= h >> np.uint32(16)
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return h


def hash01(ix: ArrayLike, iy: ArrayLike, seed: ArrayLike = 0) -> NDArray[np.float32]:
    """Uniform [0, 1) value of integer lattice points (ix, iy) under ``seed`` (broadcasting).

    Arithmetic wraps modulo 2**32 (uint32 arrays), identically on every platform.
    """
    h = _avalanche(_u32(ix) * _PRIMES[0] ^ _u32(iy) * _PRIMES[1] ^ _u32(seed) * _PRIMES[2])
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def value_noise(x: ArrayLike, y: ArrayLike, seed: ArrayLike = 0) -> NDArray[np.float32]:
    """Smooth [0, 1) noise of real coordinates: bilinear, smoothstep-weighted lattice hashes."""
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float32), np.asarray(y, dtype=np.float32))
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    corner = (4,) + (1,) * x.ndim
    ix = x0.astype(np.int64) + _DX.reshape(corner)
    iy = y0.astype(np.int64) + _DY.reshape(corner)
    corners = hash01(ix, iy, np.asarray(seed)[None])  # all four lattice corners in one pass
    top = corners[0] * (1 - fx) + corners[1] * fx
    bottom = corners[2] * (1 - fx) + corners[3] * fx
    return top * (1 - fy) + bottom * fy


def fractal_noise(
    x: ArrayLike, y: ArrayLike, seed: ArrayLike = 0, octaves: int = 3
) -> NDArray[np.float32]:
    """``octaves`` layers of value noise (each twice the frequency, half the weight), in [0, 1)."""
    x, y = np.asarray(x, dtype=np.float32), np.asarray(y, dtype=np.float32)
    total = np.zeros(np.broadcast(x, y).shape, dtype=np.float32)
    weight, norm = 1.0, 0.0
    for octave in range(octaves):
        scale = float(1 << octave)
        total += weight * value_noise(x * scale, y * scale, np.asarray(seed) + 101 * octave)
        norm += weight
        weight *= 0.5
    return total / norm
