"""Waveforms of a field program: pure functions of time (arrays in, arrays out, SI).

Each returns the dimensionless factor that multiplies the program's amplitude at times
``t`` (s, any shape):

* ``constant``: 1.
* ``square``: on/off.  In each period the factor rises from 0 to 1 during ``rise_time``
  (a half-cosine ramp: continuous with a continuous slope, so an implicit integrator sees
  no kink), holds 1 until ``duty * period`` after the start of the period, falls to 0 during
  ``rise_time`` and stays 0 for the rest of the period.  ``duty`` is the fraction of the period
  from the start of the rise to the start of the fall; it must leave room for both ramps
  (``rise_time <= duty * period`` and ``duty * period + rise_time <= period``).
  ``rise_time = 0`` gives a sharp switch (the value at an edge is the value after it).
* ``sine``: ``sin(2 pi t / period + phase)``.
* ``ramp``: 0 at t = 0, rising linearly to 1 at ``t = period``, then held at 1 (a slow
  switch-on; before t = 0 it is 0).
* ``rotating`` (vector): ``cos(w t + phase) d + sin(w t + phase) (a x d)``, w = 2 pi / period,
  for a unit ``direction`` d and a rotation ``axis`` a perpendicular to it (right-handed).
* ``table`` (vector): piecewise-linear interpolation of rows (t, Bx, By, Bz), held at the
  first and last rows outside their time range.
"""
from __future__ import annotations

import numpy as np


def half_cosine(s):
    """0 for s <= 0, 1 for s >= 1, (1 - cos(pi s))/2 in between."""
    s = np.clip(s, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * s))


def square(t, period, duty, rise_time):
    """The on/off factor (module docstring) at times t."""
    tau = np.mod(np.asarray(t, float), period)
    on = duty * period
    if rise_time > 0.0:
        return half_cosine(tau / rise_time) - half_cosine((tau - on) / rise_time)
    return (tau < on).astype(float)


def sine(t, period, phase=0.0):
    return np.sin(2.0 * np.pi * np.asarray(t, float) / period + phase)


def ramp(t, period):
    return np.clip(np.asarray(t, float) / period, 0.0, 1.0)


def rotating(t, period, direction, axis, phase=0.0):
    """Unit vectors (..., 3) of a field rotating about ``axis`` (perpendicular to
    ``direction``), starting along ``direction`` at t = -phase / w."""
    w = 2.0 * np.pi / period * np.asarray(t, float) + phase
    d = np.asarray(direction, float)
    e = np.cross(np.asarray(axis, float), d)
    return np.cos(w)[..., None] * d + np.sin(w)[..., None] * e


def table(t, rows):
    """Piecewise-linear B (..., 3) at times t from rows (M, 4) of (t, Bx, By, Bz)."""
    rows = np.asarray(rows, float)
    t = np.asarray(t, float)
    return np.stack([np.interp(t, rows[:, 0], rows[:, 1 + k]) for k in range(3)], axis=-1)
