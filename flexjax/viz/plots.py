"""Figures people would rather look at than read (matplotlib, Agg backend).

Every function returns the figure path; nothing here changes global state.
"""

from __future__ import annotations

import pathlib

import numpy as np

from flexjax.model import analysis
from flexjax._util.io import save_figure


def figure(rows=1, cols=1, size=(8, 4)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def joint_angles(path, t, q, target=None, labels=None) -> pathlib.Path:
    """Joint angles [T, nj] (rad) vs time, in degrees, with targets dashed."""
    fig, ax = figure()
    ax = ax[0, 0]
    for j in range(q.shape[1]):
        name = labels[j] if labels else f"joint {j + 1}"
        (line,) = ax.plot(t, np.rad2deg(q[:, j]), label=name)
        if target is not None:
            ax.plot(t, np.rad2deg(target[:, j]), "--", color=line.get_color(), lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [deg]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    return save_figure(fig, path)


def strains(path, t, strain, strain_paper=None) -> pathlib.Path:
    """Root strains [T, nl, 2] vs time (pitch-plane and out-of-plane), per link."""
    nl = strain.shape[1]
    fig, axes = figure(nl, 1, size=(8, 2.6 * nl))
    for i in range(nl):
        ax = axes[i, 0]
        ax.plot(t, strain[:, i, 0], label="bending, pitch plane (moment / ZE)")
        ax.plot(t, strain[:, i, 1], label="bending, out of plane", alpha=0.7)
        if strain_paper is not None:
            ax.plot(t, strain_paper[:, i], ":", label="paper: Fy·0.02 / ZE")
        ax.set_ylabel(f"link {i + 1} strain [-]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    return save_figure(fig, path)


def spectrum(path, signal, dt, n_peaks=3, title="link 1 root strain") -> pathlib.Path:
    """Welch power spectrum with its largest peaks annotated."""
    freqs, psd = analysis.power_spectrum(signal, dt)
    peaks = analysis.spectral_peaks(freqs, psd, n=n_peaks)
    fig, ax = figure()
    ax = ax[0, 0]
    ax.semilogy(freqs, psd)
    for f, p in peaks:
        ax.annotate(f"{f:.1f} Hz", (f, p), textcoords="offset points", xytext=(4, 6), fontsize=8)
        ax.plot([f], [p], "o", ms=4, color="C3")
    ax.set_xlim(0, 60)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("PSD [1/Hz]")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    return save_figure(fig, path)


def lines(path, x, series: dict, xlabel: str, ylabel: str, title: str = "", logy: bool = False) -> pathlib.Path:
    """Generic multi-line plot: ``series`` maps label -> y array."""
    fig, ax = figure()
    ax = ax[0, 0]
    for label, y in series.items():
        (ax.semilogy if logy else ax.plot)(x, y, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def training_progress(path, columns: dict, title: str = "", algo: str | None = None) -> pathlib.Path:
    """Learning curves of one run from its ``progress.csv`` columns (:func:`flexjax.rl.train.read_progress`).

    Return, tip error and |strain| (whichever the rows have) against env steps, so that a run resumed over
    several processes reads as one curve. TRPO's rows (``algo="trpo"``) give each metric's final value over
    the iteration's finished episodes (sampled actions); PPO's its evaluation episodes' mean over the episode.
    """
    when = {"trpo": "final ", "ppo": "episode-mean "}.get(algo, "")
    panels = [(k, label) for k, label in (("episode_return", "episode return"), ("tip_error", f"{when}tip error (m)"),
                                          ("distance", f"{when}distance"), ("strain_abs", f"{when}|strain|"))
              if k in columns]
    if "steps" not in columns or not panels:
        raise ValueError("progress: needs a 'steps' column and one of episode_return / tip_error / distance / "
                         f"strain_abs, got {sorted(columns)}")
    fig, axes = figure(1, len(panels), size=(4.2 * len(panels), 3.6))
    steps = np.asarray(columns["steps"], float)
    for ax, (key, label) in zip(axes[0], panels):
        y = np.asarray(columns[key], float)
        ok = np.isfinite(y)
        ax.plot(steps[ok], y[ok], lw=1.2)
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        if key != "episode_return" and np.all(y[ok] > 0) and ok.any():
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)
