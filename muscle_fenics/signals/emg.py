"""From raw EMG to activation: the standard processing chain and activation dynamics.

Raw EMG e(t) (V or mV, one channel), sampled at f_s:

1. DC removal: the record's mean subtracted (offline; causal: left to the band-pass, whose
   high-pass edge removes DC anyway);
2. band-pass Butterworth of order n (``order``, 4) between ``band`` = (20, 450) Hz, the
   surface-EMG band recommended by SENIAM and De Luca et al. 2010 (J Biomech 43:1573);
3. full-wave rectification |·|;
4. low-pass Butterworth of order n at ``lowpass`` = 6 Hz: the linear envelope (Winter, Biomechanics
   and Motor Control of Human Movement, 4th ed. 2009; Buchanan et al. 2004 use 3-10 Hz);
5. normalisation by the MVC envelope peak (given, from a separate MVC recording processed by the
   same chain, or the record's own maximum, with a warning) and clipping to [0, 1]: the
   neural excitation u(t);
6. activation dynamics (:class:`Dynamics`):

   - ``zajac``: Zajac 1989 (Crit Rev Biomed Eng 17:359), da/dt = (u − (β + (1 − β) u) a)/τ_act,
     β = τ_act/τ_deact, τ_act = 15 ms and τ_deact = 50 ms (within Zajac's 12-20 and 24-200 ms;
     OpenSim's FirstOrderActivationDynamicModel uses 10 and 40 ms). With u constant over a
     sample the equation is linear in a and is integrated exactly:
     a ← a∞ + (a − a∞) exp(−c h/τ_act), c = β + (1 − β) u, a∞ = u/c — a step from rest gives
     1 − exp(−t/τ_act), a release exp(−t/τ_deact), to round-off.
   - ``buchanan``: Buchanan et al. 2004 (J Appl Biomech 20:367), on the excitation resampled to
     ``rate`` = 1 kHz: the recursive filter w_k = α u_{k−d} − β1 w_{k−1} − β2 w_{k−2},
     β1 = γ1 + γ2, β2 = γ1 γ2, α = 1 + β1 + β2 (unit gain), |γ1|, |γ2| < 1 (stable), with
     γ1 = γ2 = −0.95 (a critically damped pair, 20 ms at 1 kHz) and the electromechanical delay
     d = 10 ms, then the non-linear shape a = (e^{A w} − 1)/(e^A − 1), A = −1.5 (−3 < A < 0).

Offline, the filters run forward and backward (zero phase, ``sosfiltfilt``); ``causal`` runs
them forward only (``sosfilt``), which a live stream allows, at the cost of a lag (measured in
the README). :class:`StreamingChain` is the causal chain fed sample by sample; it gives the same
values as the causal offline chain.
"""

from __future__ import annotations

import csv
import enum
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class EmgError(ValueError):
    """An EMG record or setting that cannot be used; ``key`` names the setting."""

    def __init__(self, key: str, value: object, reason: str):
        self.key, self.value, self.reason = key, value, reason
        super().__init__(f"{key} = {value!r}: {reason}")


class Dynamics(str, enum.Enum):
    """Activation dynamics: ``zajac`` (first order, Zajac 1989), ``buchanan`` (second-order
    recursive filter with a non-linear shape factor, Buchanan et al. 2004), ``none`` (a = u)."""

    ZAJAC = "zajac"
    BUCHANAN = "buchanan"
    NONE = "none"


@dataclass(frozen=True, slots=True)
class EmgProcessing:
    """The chain's parameters (see the module docstring); times in s, frequencies in Hz."""

    band: tuple[float, float] = (20.0, 450.0)
    lowpass: float = 6.0
    order: int = 4
    causal: bool = False
    dynamics: Dynamics = Dynamics.ZAJAC
    activation_time: float = 0.015
    deactivation_time: float = 0.050
    gamma: tuple[float, float] = (-0.95, -0.95)
    delay: float = 0.010
    shape_factor: float = -1.5
    rate: float = 1000.0

    def __post_init__(self):
        lo, hi = self.band
        if not 0 < lo < hi:
            raise EmgError("activation.emg.band", list(self.band), "need 0 < low < high (Hz)")
        if self.lowpass <= 0:
            raise EmgError("activation.emg.lowpass", self.lowpass, "must be > 0 Hz")
        if self.order < 1:
            raise EmgError("activation.emg.order", self.order, "must be >= 1")
        if not 0 < self.activation_time <= self.deactivation_time:
            raise EmgError("activation.emg.activation_time", self.activation_time,
                           "need 0 < activation_time <= deactivation_time")
        if not all(-1 < g < 1 for g in self.gamma):
            raise EmgError("activation.emg.gamma", list(self.gamma),
                           "each must be in (-1, 1) (a stable filter)")
        if not -3 < self.shape_factor < 0:
            raise EmgError("activation.emg.shape_factor", self.shape_factor,
                           "must be in (-3, 0) (Buchanan et al. 2004)")
        if not 0 <= self.delay <= MAX_DELAY:
            raise EmgError("activation.emg.delay", self.delay,
                           f"must be in [0, {MAX_DELAY}] s (electromechanical delays are "
                           "10-100 ms)")
        if not MIN_TIME_CONSTANT <= self.activation_time <= MAX_TIME_CONSTANT:
            raise EmgError("activation.emg.activation_time", self.activation_time,
                           f"must be in [{MIN_TIME_CONSTANT}, {MAX_TIME_CONSTANT}] s")
        if self.deactivation_time > MAX_TIME_CONSTANT:
            raise EmgError("activation.emg.deactivation_time", self.deactivation_time,
                           f"must be <= {MAX_TIME_CONSTANT} s")
        lo_rate, hi_rate = RESAMPLING_RATES
        if not lo_rate <= self.rate <= hi_rate:
            raise EmgError("activation.emg.rate", self.rate,
                           f"must be in [{lo_rate:g}, {hi_rate:g}] Hz (buchanan's γ are per "
                           "sample at this rate)")


MAX_DELAY = 0.5
"""s: the longest electromechanical delay accepted (measured ones: 10-100 ms)."""
MIN_TIME_CONSTANT, MAX_TIME_CONSTANT = 1e-4, 1.0
"""s: the accepted activation/deactivation time constants (Zajac: 12-20 and 24-200 ms)."""
RESAMPLING_RATES = (100.0, 100_000.0)
"""Hz: buchanan's accepted resampling rates."""
MAX_RESAMPLED = 10_000_000
"""Samples of buchanan's resampled excitation (8 bytes each) a record may need."""
MIN_CUTOFF_FRACTION = 1e-5
"""Butterworth cut-offs below this fraction of the sampling rate are refused: the filter's
design is singular there (measured: scipy raises at 1e-300 Hz)."""


# ------------------------------------------------------------------ records
def read_record(path: Path, column: str | None, key: str = "activation.emg.file"
                ) -> tuple[np.ndarray, np.ndarray, str]:
    """(times, samples, column) of one channel of an EMG record: a CSV with a header whose
    first column is the time (s) and the others channels, an OpenSim .sto/.mot, or a C3D
    file's analog channel (ezc3d). Non-increasing times, NaN, empty records are refused."""
    suffix = path.suffix.lower()
    if suffix in (".sto", ".mot"):
        from muscle_fenics.signals.opensim import read_sto

        labels, data = read_sto(path, key)
        table = dict(zip(labels, data.T, strict=True))
        times = table.pop(labels[0])
    elif suffix == ".c3d":
        times, table = _read_c3d(path, key)
    else:
        times, table = _read_csv(path, key)
    if not table:
        raise EmgError(key, str(path), "holds no channel")
    name = column or next(iter(table))
    if name not in table:
        raise EmgError("activation.emg.column", name,
                       f"not in {path.name} (channels: {', '.join(table)})")
    x = np.asarray(table[name], dtype=np.float64)
    _check_times(times, key, path)
    if not np.all(np.isfinite(x)):
        i = int(np.flatnonzero(~np.isfinite(x))[0])
        raise EmgError(key, str(path), f"sample {i} of {name!r} is not a finite number")
    return times, x, name


def _read_csv(path: Path, key: str):
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = [r for r in csv.reader(f) if r and "".join(r).strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise EmgError(key, str(path), f"cannot read it ({exc})") from None
    if len(rows) < 2:
        raise EmgError(key, str(path), "needs a header and samples")
    header = [c.strip() for c in rows[0]]
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]])
    except ValueError:
        raise EmgError(key, str(path), "holds a value that is not a number") from None
    if data.ndim != 2 or data.shape[1] != len(header) or len(header) < 2:
        raise EmgError(key, str(path), "rows must match the header (time, channels...)")
    return data[:, 0], {h: data[:, k] for k, h in enumerate(header) if k > 0}


def _read_c3d(path: Path, key: str):
    try:
        import ezc3d
    except ImportError:  # pragma: no cover - installed by make setup
        raise EmgError(key, str(path), "C3D needs ezc3d (pip install --no-deps ezc3d)") from None
    try:
        c = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises RuntimeError and others
        raise EmgError(key, str(path), f"cannot read it as C3D ({exc})") from None
    rate = float(c["parameters"]["ANALOG"]["RATE"]["value"][0])
    labels = [s.strip() for s in c["parameters"]["ANALOG"]["LABELS"]["value"]]
    analogs = np.asarray(c["data"]["analogs"])[0]  # (channels, samples)
    promised = _c3d_header_frames(path)
    frames = c["header"]["points"]
    read = int(frames["last_frame"]) - int(frames["first_frame"]) + 1
    if promised is not None and read < promised:
        raise EmgError(key, str(path), f"holds {read} frames, its header says {promised} "
                       "(the file is cut short)")
    times = np.arange(analogs.shape[1]) / rate
    return times, {lab: analogs[k] for k, lab in enumerate(labels)}


def _c3d_header_frames(path: Path) -> int | None:
    """The frame count of a C3D file's header block (16-bit words 4 and 5, first and last
    frame, little-endian as Intel and DEC files store them), which ezc3d replaces by what it
    could read; None where the header cannot tell (a 16-bit last frame that overflowed)."""
    with open(path, "rb") as f:
        head = f.read(10)
    if len(head) < 10:
        return None
    first, last = (int.from_bytes(head[i:i + 2], "little") for i in (6, 8))
    if last >= 0xFFFF or last < first:
        return None
    return last - first + 1


def covers(times: np.ndarray, t_end: float, key: str, path: Path) -> None:
    """A record that drives a run must cover [0, t_end] to within one sample period: an EMG
    record is never extrapolated (its activation before the first or after the last sample
    is unknown)."""
    h = 1.0 / sampling_rate(times)
    if times[0] > h * 1.001 or times[-1] < t_end - h * 1.001:
        raise EmgError(key, str(path), f"covers [{times[0]:.9g}, {times[-1]:.9g}] s, the run "
                       f"[0, {t_end:.6g}] s (set solver.t_end <= {times[-1]:.6g}, or give a "
                       "record from t = 0)")


def _check_times(t: np.ndarray, key: str, path: Path) -> None:
    if len(t) < 16:
        raise EmgError(key, str(path), f"holds {len(t)} samples (too few to filter)")
    if not np.all(np.isfinite(t)):
        raise EmgError(key, str(path), "holds a time that is not a finite number")
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise EmgError(key, str(path), f"time {t[i]} at sample {i} does not increase "
                       "(non-monotone or duplicate)")
    if uniform_period(t) is None:
        raise EmgError(key, str(path), "the sampling is not uniform (the filters need a "
                       "fixed rate)")


UNIFORM_SAMPLING = 0.01
"""Sample intervals may differ from their median by this fraction (the filters need a fixed
rate): records and streams alike."""


def uniform_period(t: np.ndarray) -> float | None:
    """The median sample interval of increasing times ``t``, None if the intervals differ
    by more than :data:`UNIFORM_SAMPLING` of it."""
    dt = np.diff(t)
    h = float(np.median(dt))
    return None if np.ptp(dt) > UNIFORM_SAMPLING * h else h


def sampling_rate(t: np.ndarray) -> float:
    return 1.0 / float(np.median(np.diff(t)))


# ------------------------------------------------------------------ the chain
def _sos(p: EmgProcessing, fs: float, key: str = "activation.emg.band"):
    from scipy import signal

    lo, hi = p.band
    floor = MIN_CUTOFF_FRACTION * fs
    if hi >= 0.5 * fs:
        raise EmgError(key, list(p.band), f"the band's upper edge must lie below the Nyquist "
                       f"frequency {0.5 * fs:g} Hz of a record sampled at {fs:g} Hz")
    if lo < floor:
        raise EmgError(key, list(p.band), f"the band's lower edge must be >= {floor:.3g} Hz "
                       f"({MIN_CUTOFF_FRACTION:g} of the sampling rate {fs:g} Hz)")
    if not floor <= p.lowpass < 0.5 * fs:
        raise EmgError("activation.emg.lowpass", p.lowpass,
                       f"must lie in [{floor:.3g}, {0.5 * fs:g}) Hz for a record sampled at "
                       f"{fs:g} Hz")
    filters = []
    for name, value, edges, kind in ((key, list(p.band), [lo, hi], "bandpass"),
                                     ("activation.emg.lowpass", p.lowpass, p.lowpass,
                                      "lowpass")):
        try:
            sos = signal.butter(p.order, edges, btype=kind, fs=fs, output="sos")
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise EmgError(name, value, f"no Butterworth filter of order {p.order} at "
                           f"{fs:g} Hz ({exc})") from None
        if not np.all(np.isfinite(sos)):
            raise EmgError(name, value, f"the Butterworth filter of order {p.order} at "
                           f"{fs:g} Hz is not finite")
        filters.append(sos)
    return tuple(filters)


def envelope(x: np.ndarray, fs: float, p: EmgProcessing) -> np.ndarray:
    """Steps 1-4: the linear envelope (the record's unit)."""
    from scipy import signal

    band, low = _sos(p, fs)
    if p.causal:
        return signal.sosfilt(low, np.abs(signal.sosfilt(band, x)))
    y = signal.sosfiltfilt(band, x - np.mean(x))
    return signal.sosfiltfilt(low, np.abs(y))


def excitation(env: np.ndarray, mvc: float) -> np.ndarray:
    """Step 5: u = clip(envelope / MVC, 0, 1)."""
    return np.clip(env / mvc, 0.0, 1.0)


def zajac(u: np.ndarray, h: float, tau_act: float, tau_deact: float, a0: float = 0.0):
    """Zajac's first-order dynamics integrated exactly for u constant over each sample
    (u[k] held over [t_k, t_k + h]); returns a at the sample times (a[0] = a0)."""
    beta = tau_act / tau_deact
    a = np.empty(len(u))
    a[0] = a0
    for k in range(1, len(u)):
        uk = u[k - 1]
        c = beta + (1.0 - beta) * uk
        a_inf = uk / c
        a[k] = a_inf + (a[k - 1] - a_inf) * np.exp(-c * h / tau_act)
    return a


def buchanan(u: np.ndarray, h: float, gamma: tuple[float, float], delay: float,
             shape: float) -> np.ndarray:
    """Buchanan et al.'s recursion at the sample period h, then the shape factor."""
    g1, g2 = gamma
    b1, b2 = g1 + g2, g1 * g2
    alpha = 1.0 + b1 + b2
    d = int(round(delay / h))
    w = np.zeros(len(u))
    for k in range(len(u)):
        e = u[k - d] if k >= d else 0.0
        w[k] = alpha * e - b1 * (w[k - 1] if k >= 1 else 0.0) - b2 * (w[k - 2] if k >= 2 else 0.0)
    return (np.exp(shape * w) - 1.0) / (np.exp(shape) - 1.0)


def activation_from_excitation(t: np.ndarray, u: np.ndarray, p: EmgProcessing
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Step 6 on (t, u); returns (times, a) (Buchanan's on its resampled grid)."""
    if p.dynamics == Dynamics.NONE:
        return t, u
    if p.dynamics == Dynamics.ZAJAC:
        return t, zajac(u, float(np.median(np.diff(t))), p.activation_time,
                        p.deactivation_time)
    h = 1.0 / p.rate
    n = (t[-1] - t[0]) * p.rate
    if n > MAX_RESAMPLED:
        raise EmgError("activation.emg.rate", p.rate,
                       f"resampling the {t[-1] - t[0]:.4g} s record at it takes {n:.3g} "
                       f"samples (at most {MAX_RESAMPLED:.0e}, {8 * MAX_RESAMPLED / 1e9:.1f} GB)")
    tr = np.arange(t[0], t[-1] + 0.5 * h, h)
    return tr, np.clip(buchanan(np.interp(tr, t, u), h, p.gamma, p.delay, p.shape_factor),
                       0.0, 1.0)


@dataclass(frozen=True)
class ProcessedEmg:
    """The chain's stages at the record's sample times (activation on its own grid)."""

    times: np.ndarray
    raw: np.ndarray
    envelope: np.ndarray
    excitation: np.ndarray
    activation_times: np.ndarray
    activation: np.ndarray
    mvc: float
    warnings: tuple[str, ...] = ()


def process(t: np.ndarray, x: np.ndarray, p: EmgProcessing, mvc: float | None = None,
            mvc_record: tuple[np.ndarray, np.ndarray] | None = None) -> ProcessedEmg:
    """The whole chain on one record; MVC: given, or from an MVC record's envelope peak, or
    the record's own envelope peak (with a warning)."""
    fs = sampling_rate(t)
    env = envelope(x, fs, p)
    warnings = []
    if mvc is None and mvc_record is not None:
        tm, xm = mvc_record
        mvc = float(np.max(envelope(xm, sampling_rate(tm), p)))
    if mvc is None:
        mvc = float(np.max(env))
        warnings.append("no MVC given: the EMG is normalised by its own envelope peak "
                        f"({mvc:.4g}), so its largest contraction is taken as maximal")
    if not mvc > 0:
        raise EmgError("activation.emg.mvc", mvc, "must be > 0")
    u = excitation(env, mvc)
    ta, a = activation_from_excitation(t, u, p)
    return ProcessedEmg(t, x, env, u, ta, a, mvc, tuple(warnings))


class StreamingChain:
    """The causal chain fed one sample at a time (a live amplifier or a replay): the
    filters' states carried from sample to sample (``sosfilt`` with ``zi``), Zajac's or no
    dynamics advanced exactly; its output equals the causal offline chain's."""

    def __init__(self, fs: float, mvc: float, p: EmgProcessing):
        from scipy import signal

        if p.dynamics == Dynamics.BUCHANAN:
            raise EmgError("activation.emg.dynamics", p.dynamics.value,
                           "streaming takes zajac or none")
        if not mvc > 0:
            raise EmgError("activation.emg.mvc", mvc, "a stream needs the MVC (> 0)")
        self.p, self.fs, self.mvc = p, fs, mvc
        self.band, self.low = _sos(p, fs)
        self._zb = np.zeros((self.band.shape[0], 2))
        self._zl = np.zeros((self.low.shape[0], 2))
        self._signal = signal
        self.a = 0.0
        self._u_prev = 0.0

    def push(self, samples: np.ndarray) -> float:
        """Feed samples (in time order); returns the activation after the last."""
        s = self._signal
        y, self._zb = s.sosfilt(self.band, np.asarray(samples, dtype=np.float64), zi=self._zb)
        env, self._zl = s.sosfilt(self.low, np.abs(y), zi=self._zl)
        u = excitation(env, self.mvc)
        if self.p.dynamics == Dynamics.NONE:
            self.a = float(u[-1])
            return self.a
        h = 1.0 / self.fs
        a = zajac(np.concatenate([[self._u_prev], u]), h, self.p.activation_time,
                  self.p.deactivation_time, self.a)
        self.a, self._u_prev = float(a[-1]), float(u[-1])
        return self.a
