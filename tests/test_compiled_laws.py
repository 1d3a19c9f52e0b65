"""The compiled autopilot law updates (sitl.guided_law, sitl.tanker_law) against the same
code interpreted."""

from __future__ import annotations

import logging
import struct

import numpy as np
import pytest

from sitl import guided_law, tanker_law
from sitl.packed import packed_buffer
from vision.jit import compiled


def _buffers(rng: np.random.Generator, m: int = 4, n: int = 6) -> tuple[np.ndarray, ...]:
    x = rng.normal(0.0, 1.0, guided_law.N_IN)
    x[15] = 200.0 + x[15]  # forward body velocity
    x[18] = abs(x[18]) * 0.02  # dt
    x[28] = 0.3  # gust filter factor
    c = np.concatenate(
        [[1.0, 2.0, 1.5, 0.5, 1.0, 3.0, 20.0, 0.2, 0.7], rng.normal(0.0, 0.1, 9), np.eye(3).ravel()]
    )
    s = rng.normal(0.0, 0.05, guided_law.state_size(m))
    s[6] = 0.0
    lim = np.array(
        [
            rng.normal(0.0, 0.1, m),
            np.full(m, 1.5),
            np.full(m, -0.3),
            np.full(m, 0.3),
            np.full(m, 0.05),
        ]
    )
    K_y = rng.normal(0.0, 0.1, (m, 24 + 2 * m))
    mix = rng.normal(0.0, 1.0, (n, 2 * m + 1))
    return x, c, s, lim, K_y, mix, np.zeros(n + m)


def test_compiled_update_equals_the_interpreted_code() -> None:
    """Same commands, flags and state (to rounding: the compiled sums may be reordered),
    over buffers that exercise the clips, the saturations and psi wrapping."""
    rng = np.random.default_rng(7)
    flags = []
    for trial in range(50):
        x, c, s, lim, K_y, mix, out = _buffers(rng)
        x[6] = rng.uniform(-3.5, 3.5)  # psi across the wrap
        s2, out2 = s.copy(), out.copy()
        guided_law.guided_update(x, c, s, lim, K_y, mix, out)
        guided_law.guided_update.py_func(x, c, s2, lim, K_y, mix, out2)
        np.testing.assert_allclose(out, out2, rtol=1e-12, atol=1e-12, err_msg=f"trial {trial}")
        np.testing.assert_allclose(s, s2, rtol=1e-12, atol=1e-12, err_msg=f"trial {trial}")
        flags.append(out[6:])
    assert np.any(np.array(flags) == 1.0) and np.any(np.array(flags) == 0.0)  # both cases


def test_compiled_tanker_update_equals_the_interpreted_code() -> None:
    """Same commands, flag, integrals and operand, with range and rate limits acting."""
    rng = np.random.default_rng(11)
    n, flags = 4, []
    for trial in range(50):
        x = rng.normal(0.0, 0.2, tanker_law.N_IN)
        x[15], x[6] = 200.0 + x[15], rng.uniform(-3.5, 3.5)  # forward speed; psi across the wrap
        x[18] = rng.uniform(0.0, 0.2)  # dt: rate steps of 0 to 0.4
        c = np.append(rng.normal(0.0, 0.1, 10), 2.0)
        c[0] += 200.0  # trim speed
        s = np.zeros(tanker_law.state_size(n))
        s[:3] = rng.normal(0.0, 0.1, 3)
        lim = np.array([rng.uniform(-0.9, 0.9, n), np.full(n, -1.0), np.full(n, 1.0)])
        c0 = tanker_law.S_COMMANDS
        s[c0 : c0 + n] = lim[0] + rng.normal(0.0, 0.02, n)  # the last commands near trim
        K = rng.normal(0.0, 0.3, (n, tanker_law.N_OPERAND))
        s2 = s.copy()
        tanker_law.tanker_update(x, c, s, lim, K)
        tanker_law.tanker_update.py_func(x, c, s2, lim, K)
        np.testing.assert_allclose(s, s2, rtol=1e-12, atol=1e-12, err_msg=f"trial {trial}")
        flags.append(s[tanker_law.S_SATURATED])
    assert set(flags) == {0.0, 1.0}


def test_packed_buffer_loads_floats_in_place() -> None:
    buf, load = packed_buffer(3)
    load(1.5, -2.0, 1e-300)
    assert buf.tolist() == [1.5, -2.0, 1e-300]
    load(0.25, 0.5, 0.75)
    assert buf.tolist() == [0.25, 0.5, 0.75]  # each load writes the one buffer
    with pytest.raises(struct.error):
        load(1.0, 2.0)  # too few values: refused, the buffer unchanged
    assert buf.tolist() == [0.25, 0.5, 0.75]


def test_compiled_falls_back_to_no_cache_where_numba_cannot_cache(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """A function with no source file (no cache location: numba refuses cache=True) is
    compiled uncached, with a warning, and runs."""
    ns: dict[str, object] = {}
    exec("def twice(x):\n    return 2.0 * x\n", ns)
    with caplog.at_level(logging.WARNING, logger="vision.jit"):
        f = compiled(ns["twice"])  # type: ignore[arg-type]
    assert f(1.5) == 3.0 and f.py_func(2.0) == 4.0
    assert "cannot cache twice" in caplog.text
