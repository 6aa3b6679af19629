"""Post-processing of time series: spectra, peaks, settling, RMS (numpy)."""

from __future__ import annotations

import numpy as np
import scipy.signal


def power_spectrum(x: np.ndarray, dt: float, segment_seconds: float = 4.0):
    """Welch power spectral density of a 1-D signal (mean removed).

    Returns ``(freqs [F] Hz, psd [F] unit^2/Hz)``.
    """
    x = np.asarray(x, dtype=float)
    nper = int(min(len(x), max(16, round(segment_seconds / dt))))
    return scipy.signal.welch(x - x.mean(), fs=1.0 / dt, nperseg=nper)


def spectral_peaks(freqs: np.ndarray, psd: np.ndarray, n: int = 3, fmin: float = 0.5, fmax: float = 100.0):
    """The ``n`` largest local maxima of a PSD in [fmin, fmax], sorted by frequency.

    Returns a list of ``(frequency Hz, psd value)``.
    """
    band = (freqs >= fmin) & (freqs <= fmax)
    f, p = freqs[band], psd[band]
    idx, _ = scipy.signal.find_peaks(np.log(p + 1e-300), prominence=0.5)
    idx = sorted(idx, key=lambda i: -p[i])[:n]
    return sorted((float(f[i]), float(p[i])) for i in idx)


def settling_time(t: np.ndarray, x: np.ndarray, t_start: float, fraction: float = 0.05, steady: float | None = None):
    """Time after ``t_start`` from which |x - steady| stays below ``fraction`` of its peak.

    ``steady`` defaults to the mean of the last 10% of the window. Returns
    ``inf`` if the signal never settles inside the window.
    """
    t, x = np.asarray(t), np.asarray(x)
    win = t >= t_start
    tw, xw = t[win], x[win]
    if steady is None:
        steady = float(np.mean(xw[-max(1, len(xw) // 10):]))
    dev = np.abs(xw - steady)
    peak = dev.max()
    if peak == 0:
        return 0.0
    above = np.nonzero(dev > fraction * peak)[0]
    if len(above) == 0:
        return 0.0
    last = above[-1]
    if last == len(xw) - 1:
        return float("inf")
    return float(tw[last + 1] - t_start)


def rms(x: np.ndarray, center: float | None = None) -> float:
    x = np.asarray(x, dtype=float)
    c = np.mean(x) if center is None else center
    return float(np.sqrt(np.mean((x - c) ** 2)))


def decay_time(t: np.ndarray, x: np.ndarray, t_start: float, t_end: float | None = None, fraction: float = 0.05):
    """Time for the envelope of an oscillation about its final value to fall to ``fraction``."""
    t = np.asarray(t)
    sel = (t >= t_start) & (t <= (t_end if t_end is not None else t[-1]))
    return settling_time(t[sel], np.asarray(x)[sel], t_start, fraction)
