"""`deeplo.io.store.half.to_float16` gives numpy's float16 bits."""

from __future__ import annotations

import numpy as np

from deeplo.io.store.half import to_float16


def test_float16_bits_match_numpy_over_a_span_of_every_exponent():
    rng = np.random.default_rng(0)
    exponents = np.arange(0, 255, dtype=np.uint32) << np.uint32(23)  # every exponent, finite ones
    mantissas = rng.integers(0, 1 << 23, (exponents.size, 4096), dtype=np.uint32)
    mantissas[:, :4] = [0, 1, 0xFFF, 0x1000]  # exact, tiny, just under and at the half-way point of the rounding
    bits = (exponents[:, None] | mantissas).reshape(-1)
    bits = np.concatenate([bits, bits | np.uint32(0x80000000)])
    values = bits.view(np.float32).reshape(2, -1, 3)
    with np.errstate(over="ignore"):
        expected = values.astype(np.float16)
    np.testing.assert_array_equal(to_float16(values).view(np.uint16), expected.view(np.uint16))


def test_float16_of_non_finite_values_and_a_strided_view():
    values = np.array([np.inf, -np.inf, np.nan, 65519.0, 65520.0, 1.0], np.float32)
    half = to_float16(values)
    assert np.isposinf(half[0]) and np.isneginf(half[1]) and np.isnan(half[2])
    assert half[3] == np.float16(65504.0) and np.isposinf(half[4]) and half[5] == 1.0
    grid = np.linspace(-1, 1, 200, dtype=np.float32).reshape(10, 20)[:, ::3]
    np.testing.assert_array_equal(to_float16(grid), grid.astype(np.float16))
