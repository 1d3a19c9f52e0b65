"""The compiled guided-law update (sitl.guided_law) against the same code interpreted."""

from __future__ import annotations

import numpy as np

from sitl import guided_law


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
