"""Performance metrics of paper section 4.3, made precise in docs/design.md. Pure functions of a recorded series.

``times (T,)`` in seconds (increasing), ``errors (T,)`` the instantaneous ``E_g/d*``.
"""

from __future__ import annotations

import numpy as np

WINDOW_S = 20.0  # length of the trailing window of W(t)
TOLERANCES = (0.05, 0.10)
_EPS = 1e-9


def _check_series(times, errors) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=float)
    e = np.asarray(errors, dtype=float)
    if t.ndim != 1 or t.shape != e.shape or len(t) == 0:
        raise ValueError(
            f"times and errors must be 1-D of equal non-zero length, got {t.shape} and {e.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(e))):
        raise ValueError("times or errors contain NaN or inf")
    if np.any(np.diff(t) <= 0):
        raise ValueError("times must be strictly increasing")
    return t, e


def trailing_mean(times, errors, window: float = WINDOW_S) -> np.ndarray:
    """``W(t_k)``: mean of the samples with time in ``[max(t_0, t_k - window), t_k]``."""
    t, e = _check_series(times, errors)
    start = np.searchsorted(t, t - window - _EPS, side="left")
    csum = np.concatenate([[0.0], np.cumsum(e)])
    end = np.arange(1, len(t) + 1)
    return (csum[end] - csum[start]) / (end - start)


def _first_time_below_until_end(t: np.ndarray, x: np.ndarray, tol: float) -> float | None:
    above = np.flatnonzero(x >= tol)
    if len(above) == 0:
        return float(t[0])
    last = above[-1]
    return None if last == len(t) - 1 else float(t[last + 1])


def convergence_time(times, errors, tol: float, window: float = WINDOW_S) -> float | None:
    """``T_converge``: the smallest t_c with ``W(t) < tol`` for every sample t in [t_c, T]; None if none."""
    t, _ = _check_series(times, errors)
    return _first_time_below_until_end(t, trailing_mean(times, errors, window), tol)


def settling_time(times, errors, tol: float) -> float | None:
    """``T_settle``: first time after which the instantaneous error stays below ``tol``; None if never."""
    t, e = _check_series(times, errors)
    return _first_time_below_until_end(t, e, tol)


def recovery_time(times, errors, event_s: float, tol: float) -> float | None:
    """Seconds from ``event_s`` (e.g. a robot stopping) until the instantaneous error stays below
    ``tol`` to the end: 0 if it never rises to ``tol`` after the event; None if it ends above."""
    t, e = _check_series(times, errors)
    after = t >= event_s - _EPS
    if not after.any():
        raise ValueError(f"event at {event_s} s after the last sample ({t[-1]} s)")
    settled = _first_time_below_until_end(t[after], e[after], tol)
    return None if settled is None else settled - float(t[after][0])


def group_formation_error(times, errors, window: float = WINDOW_S) -> float:
    """``Ē_g/d* = W(T)``: mean error over the last ``window`` seconds."""
    return float(trailing_mean(times, errors, window)[-1])


def summarize(times, errors, tolerances=TOLERANCES, window: float = WINDOW_S) -> dict:
    """All metrics of one run: group error, and per tolerance success, T_converge, T_settle."""
    out: dict[str, float | bool | None] = {
        "group_error": group_formation_error(times, errors, window)
    }
    for tol in tolerances:
        key = f"{round(tol * 100)}"
        tc = convergence_time(times, errors, tol, window)
        out[f"success_{key}"] = tc is not None
        out[f"t_converge_{key}"] = tc
        out[f"t_settle_{key}"] = settling_time(times, errors, tol)
    return out


def ring_centre(positions, d_star: float) -> int:
    """Index of the robot the others ring most closely: ``argmin_k mean_{j != k} |‖p_j - p_k‖ - d*|``.

    Diagnoses circle runs (``positions (N, 2)`` m, the last row the landmark): a run that formed
    its ring around a mobile robot instead of the landmark returns that robot's index.
    """
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError(f"positions must have shape (N >= 2, 2), got {p.shape}")
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    off = np.abs(d - d_star)
    np.fill_diagonal(off, 0.0)
    return int(np.argmin(off.sum(axis=1) / (len(p) - 1)))
