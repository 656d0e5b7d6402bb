"""Synthetic raw surface EMG with a known envelope (no recording can be downloaded here).

The standard stochastic model of surface EMG: zero-mean Gaussian noise, band-limited by a
4th-order Butterworth band-pass of 20-450 Hz and scaled to unit RMS, amplitude-modulated by the
excitation m(t) ∈ [0, 1] times the MVC RMS amplitude, plus a small white noise floor (the
amplifier's). Its full-wave rectified mean is m(t) · A · √(2/π) (Gaussian), so a correct
envelope chain recovers m(t) up to that factor and its own smoothing.

``python -m muscle_fenics.signals.synthetic_emg DIR`` writes ``emg_raw.csv`` (2 s at 2 kHz: two
bursts, to 60 % and 90 % of MVC) and ``emg_mvc.csv`` (1 s at 100 % MVC), seed 1, in mV.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

RATE = 2000.0
AMPLITUDE_MV = 1.0
"""RMS of the raw EMG at MVC, mV."""
NOISE_MV = 0.01


def burst(t: np.ndarray, t0: float, t1: float, level: float, rise: float = 0.1) -> np.ndarray:
    """A smooth trapezoid: 0 → level over ``rise`` (a raised cosine) from t0, back by t1."""
    up = np.clip((t - t0) / rise, 0.0, 1.0)
    down = np.clip((t1 - t) / rise, 0.0, 1.0)
    return level * 0.5 * (1.0 - np.cos(np.pi * np.minimum(up, down)))


def envelope_of_record(t: np.ndarray) -> np.ndarray:
    """m(t) of the shipped record: bursts to 0.6 (0.2-0.9 s) and 0.9 (1.2-1.8 s)."""
    return burst(t, 0.2, 0.9, 0.6) + burst(t, 1.2, 1.8, 0.9)


def synthetic(t: np.ndarray, m: np.ndarray, seed: int = 1) -> np.ndarray:
    """Raw EMG (mV) with excitation m at the sample times t (uniform, RATE)."""
    from scipy import signal

    rng = np.random.default_rng(seed)
    fs = 1.0 / float(np.median(np.diff(t)))
    sos = signal.butter(4, [20.0, 450.0], btype="bandpass", fs=fs, output="sos")
    carrier = signal.sosfilt(sos, rng.standard_normal(len(t) + 2000))[2000:]
    carrier /= np.sqrt(np.mean(carrier ** 2))
    return AMPLITUDE_MV * m * carrier + NOISE_MV * rng.standard_normal(len(t))


def write_csv(path: Path, t: np.ndarray, x: np.ndarray, name: str = "rectus_femoris_mV"):
    lines = [f"time_s,{name}"] + [f"{a:.6f},{b:.6f}" for a, b in zip(t, x, strict=True)]
    Path(path).write_text("\n".join(lines) + "\n")


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    t = np.arange(0.0, 2.0, 1.0 / RATE)
    write_csv(out / "emg_raw.csv", t, synthetic(t, envelope_of_record(t), seed=1))
    tm = np.arange(0.0, 1.0, 1.0 / RATE)
    write_csv(out / "emg_mvc.csv", tm, synthetic(tm, np.ones_like(tm), seed=2))


if __name__ == "__main__":
    import sys

    main(Path(sys.argv[1] if len(sys.argv) > 1 else "."))
