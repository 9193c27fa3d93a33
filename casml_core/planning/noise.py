"""Colored (power-law) Gaussian noise along a plan's horizon, for sampling-based MPC.

White noise gives every step of a sampled action sequence its own
independent perturbation; a short plan of independent kicks averages to
jitter.  Colored noise with exponent ``beta`` has power spectral density
proportional to ``1 / f**beta`` along the horizon (``beta = 0``: white;
``2``: Brownian-like, smooth), as iCEM samples it (Pinneri et al. 2020,
"Sample-efficient cross-entropy method for real-time planning").

A sequence of length ``h`` is drawn in the frequency domain: for the
``rfft`` frequencies ``f_k = k / h`` (``k = 0 … h // 2``; the zero
frequency takes ``f_1``'s scale), ``X_k = s_k (a_k + i b_k)`` with
``s_k = f_k ** (-beta / 2)`` and standard normal ``a_k, b_k``; at ``k = 0``
and, for even ``h``, at ``k = h / 2`` the transform is real: ``b_k`` is zero
and ``a_k`` is scaled by ``√2`` (so that ``beta = 0`` is exactly white:
the real and imaginary parts of a white sequence's other coefficients have
half the variance of those two).  Then ``x = irfft(X, h)``.  Every step of
``x`` has the same variance (:func:`colored_variance`), and the draw is
divided by its square root, so each step is standard normal and only the
correlation between steps changes with ``beta``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["colored_noise", "colored_variance"]


def _scales(horizon: int, beta: float) -> NDArray:
    freqs = np.fft.rfftfreq(horizon)
    if horizon > 1:
        freqs[0] = freqs[1]
    else:
        freqs[0] = 1.0
    return freqs ** (-beta / 2.0)


def colored_variance(horizon: int, beta: float) -> float:
    """The variance of each step of ``irfft(X, horizon)`` before normalisation.

    Parameters
    ----------
    horizon : int
        Steps of the sequence, ``>= 1``.
    beta : float
        Spectral exponent.

    Returns
    -------
    float
        ``(2 s_0² + 4 Σ s_k² + 2 s_{h/2}²) / h²``, the sum over the
        frequencies with both a real and an imaginary part (each enters the
        inverse transform twice, as itself and its conjugate: ``4 s_k²``);
        the real-only ones (``k = 0``, and ``h / 2`` for even ``h``) enter
        once, with their variance 2.
    """
    s2 = _scales(horizon, beta) ** 2
    if horizon % 2 == 0 and horizon > 1:
        inner, nyquist = s2[1:-1], s2[-1]
    else:
        inner, nyquist = s2[1:], 0.0
    return float((2.0 * s2[0] + 4.0 * inner.sum() + 2.0 * nyquist) / horizon**2)


def colored_noise(
    rng: np.random.Generator, n: int, horizon: int, action_dim: int, beta: float
) -> NDArray:
    """Standard-normal noise, power-law correlated along the horizon.

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness (one ``standard_normal`` draw of shape
        ``(2, n, action_dim, horizon // 2 + 1)``).
    n : int
        Sequences.
    horizon : int
        Steps of each sequence.
    action_dim : int
        Action dimensions (independent of each other).
    beta : float
        Spectral exponent, ``>= 0`` (0: white; 2: smooth).

    Returns
    -------
    ndarray of shape (n, horizon, action_dim)
        Each entry standard normal; entries of one sequence and dimension
        correlated along the horizon.
    """
    scales = _scales(horizon, beta)
    parts = rng.standard_normal((2, n, action_dim, len(scales)))
    real_only = [0, -1] if horizon % 2 == 0 else [0]
    parts[1, ..., real_only] = 0.0
    parts[0, ..., real_only] *= np.sqrt(2.0)
    spectrum = scales * (parts[0] + 1j * parts[1])
    series = np.fft.irfft(spectrum, n=horizon, axis=-1) / np.sqrt(colored_variance(horizon, beta))
    return np.ascontiguousarray(np.swapaxes(series, 1, 2))
