"""Field programs: the applied field as a function of time.

    B(x, t) = s * [ B * f(t) * d            (uniform part: a waveform, or a rotating field,
                                             or a table of (t, Bx, By, Bz))
                    + g(t) * G (x - origin)  (a uniform gradient, switched on at gradient_on)
                    + sum of magpylib sources at their positions at t ]

with s = 1 unless a quasi-static sweep scales the whole program (``program.at(t, scale=s)``;
the coupled solver's load parameter).  ``f`` is a waveform of
:mod:`magflex.fields.waveforms`; ``g(t)`` rises from 0 to 1 over ``rise_time`` (half-cosine)
from ``gradient_on`` (default 0 s: the gradient is on from the start).  Why the gradient has
its own switch and not the waveform: the paper's transporter grips with a constant uniform
field and then adds a small gradient to move.

``G`` is a constant tensor dB_i/dx_j (T/m): a 3 x 3 matrix, symmetric and traceless (curl B =
div B = 0 in the current-free matrix), or a number g: the axisymmetric gradient about
``gradient_axis`` (default ``direction``), dB_a/da = g, dB_perp/dperp = -g/2.

Magnetic sources are magpylib objects (see :mod:`magflex.fields.sources`), optionally moving
along a path (positions at times, interpolated linearly).

``program.at(t)`` returns an :class:`~magflex.fields.AppliedField` (value and gradient at any
points), what every magnetic solver takes.  SI inside; every argument may be a string with
units ("100 mT", "0.5 s", "2 T/m").
"""
from __future__ import annotations

import numpy as np

from ..errors import MagflexInputError
from ..units import MU0, to_si, vector_to_si
from ..validate import array, fail, unit_vector
from . import AppliedField, GradientField
from . import waveforms as wf

WAVEFORMS = ("constant", "square", "sine", "ramp", "rotating", "table")
PERIODIC = ("square", "sine", "ramp", "rotating")   # the waveforms that need a period


class ProgramField(AppliedField):
    """The program's field at one time: uniform B0 (3,) T + G (x - origin) + sources, all
    times ``scale``.  ``uniform`` is true without a gradient or sources."""

    def __init__(self, B0, G, origin, sources=(), scale=1.0):
        self.B0 = np.asarray(B0, float)
        self.G = np.asarray(G, float)
        self.origin = np.asarray(origin, float)
        self.sources = list(sources)
        self.scale = float(scale)
        self.uniform = not self.sources and not np.any(self.G)
        self._magnets = None

    def _source_field(self):
        if self._magnets is None and self.sources:
            from . import MagpylibField

            self._magnets = MagpylibField(self.sources)
        return self._magnets

    def H(self, points):
        p = array(points, "points", (-1, 3))
        H = (self.B0 + (p - self.origin) @ self.G.T) / MU0
        if self.sources:
            H = H + self._source_field().H(p)
        return self.scale * H

    def grad_H(self, points):
        p = array(points, "points", (-1, 3))
        g = np.broadcast_to(self.G / MU0, (p.shape[0], 3, 3)).copy()
        if self.sources:
            g = g + self._source_field().grad_H(p)
        return self.scale * g

    def __repr__(self):
        return (f"ProgramField(B0={(self.scale * self.B0).tolist()} T, "
                f"G={(self.scale * self.G).tolist()} T/m, {len(self.sources)} sources)")


class FieldProgram:
    """An applied-field program (module docstring).

    Parameters
    ----------
    B : amplitude of the uniform part (T or "100 mT"); not with ``waveform="table"``.
    direction : its direction (3-vector); the starting direction of a rotating field.
    waveform : one of :data:`WAVEFORMS`.
    period : s; needed by square, sine, ramp (its duration) and rotating.
    duty : square wave: fraction of the period from the start of the rise to the start of
        the fall, in (0, 1].
    rise_time : s; the half-cosine ramp of the square wave's edges and of the gradient's
        switch-on (default 0: sharp).
    phase : rad, for sine and rotating.
    axis : rotation axis of a rotating field (perpendicular to ``direction``).
    table : rows (t, Bx, By, Bz): numbers in s and T, or strings with units.
    gradient : a number (T/m, axial about ``gradient_axis``) or a 3 x 3 tensor, or None.
    gradient_axis : default ``direction``.
    gradient_on : s; when the gradient switches on (default 0).
    origin : m; where the gradient's contribution vanishes.
    sources : magpylib sources, or :class:`~magflex.fields.sources.MovingSource`.
    """

    def __init__(self, B=None, direction=(1.0, 0.0, 0.0), waveform="constant", period=None,
                 duty=0.5, rise_time=0.0, phase=0.0, axis=(0.0, 0.0, 1.0), table=None,
                 gradient=None, gradient_axis=None, gradient_on=0.0, origin=(0.0, 0.0, 0.0),
                 sources=()):
        if waveform not in WAVEFORMS:
            fail("waveform", f"one of {', '.join(WAVEFORMS)}", waveform)
        self.waveform = waveform
        self.direction = unit_vector(direction, "direction")
        self.period = None if period is None else float(to_si(period, "time", "period"))
        if waveform in PERIODIC:
            if self.period is None:
                fail("period", f"a positive time for waveform {waveform!r} (e.g. '0.5 s')", period)
            if not self.period > 0:
                fail("period", "a positive time (e.g. '0.5 s')", period)
        self.duty = float(duty)
        self.rise_time = float(to_si(rise_time, "time", "rise_time"))
        if not self.rise_time >= 0:
            fail("rise_time", "a time >= 0", rise_time)
        if waveform == "square":
            if not 0 < self.duty <= 1:
                fail("duty", "a fraction in (0, 1]", duty)
            on = self.duty * self.period
            if self.rise_time > on or on + self.rise_time > self.period * (1 + 1e-12):
                fail("rise_time", f"at most duty * period = {on:.6g} s and at most "
                     f"(1 - duty) * period = {self.period - on:.6g} s (both edges fit in a period)",
                     rise_time)
        self.phase = float(phase)
        if waveform == "table":
            if B is not None:
                raise MagflexInputError("Input B must not be given with waveform='table' (the "
                                        "table's rows give the field)")
            self.B = 0.0
            self.table = _table(table)
        else:
            if table is not None:
                fail("table", "given only with waveform='table'", "a table")
            self.B = 0.0 if B is None else float(to_si(B, "magnetic_flux_density", "B"))
            self.table = None
        self.axis = None
        if waveform == "rotating":
            a = unit_vector(axis, "axis")
            if abs(float(a @ self.direction)) > 1e-9:
                fail("axis", "perpendicular to direction (the field rotates in the plane normal "
                     "to the axis)", list(axis))
            self.axis = a
        self.origin = vector_to_si(origin, "length", "origin")
        self.G = _gradient(gradient, self.direction if gradient_axis is None else gradient_axis)
        self.gradient_on = float(to_si(gradient_on, "time", "gradient_on"))
        from .sources import MovingSource

        self.sources = [s if isinstance(s, MovingSource) else MovingSource(s) for s in
                        (sources if isinstance(sources, (list, tuple)) else [sources])]

    # -- the pieces -------------------------------------------------------------------------
    def uniform(self, t):
        """The uniform part B(t) (..., 3) in T at times t (s)."""
        t = np.asarray(to_si(t, "time", "t"), float)
        w = self.waveform
        if w == "table":
            return wf.table(t, self.table)
        if w == "rotating":
            return self.B * wf.rotating(t, self.period, self.direction, self.axis, self.phase)
        if w == "constant":
            f = np.ones_like(t)
        elif w == "square":
            f = wf.square(t, self.period, self.duty, self.rise_time)
        elif w == "sine":
            f = wf.sine(t, self.period, self.phase)
        else:
            f = wf.ramp(t, self.period)
        return self.B * f[..., None] * self.direction

    def gradient_factor(self, t):
        """g(t): 0 before ``gradient_on``, rising over ``rise_time`` to 1."""
        t = np.asarray(to_si(t, "time", "t"), float)
        if self.rise_time > 0:
            return wf.half_cosine((t - self.gradient_on) / self.rise_time)
        return (t >= self.gradient_on).astype(float)

    def at(self, t=0.0, scale=1.0) -> ProgramField:
        """The applied field at time t (s), times ``scale``."""
        t = float(to_si(t, "time", "t"))
        if not np.isfinite(scale):
            fail("scale", "a finite number", scale)
        B0 = self.uniform(t)
        G = float(self.gradient_factor(t)) * self.G
        return ProgramField(B0, G, self.origin, [s.at(t) for s in self.sources], scale)

    def breakpoints(self, t0, t1):
        """Times in (t0, t1] where the program is not smooth (a square wave's edges and the
        ends of its rises, a ramp's end, a table's rows, the gradient's switch-on): a time
        integrator ends its steps on them."""
        t0, t1 = float(t0), float(t1)
        out = []
        P = self.period
        if self.waveform in ("square", "ramp") and P:
            edges = ([0.0, self.duty * P] if self.waveform == "square" else [0.0, P])
            if self.waveform == "square" and self.rise_time > 0:
                edges += [e + self.rise_time for e in edges]
            k0 = int(np.floor(t0 / P)) if self.waveform == "square" else 0
            k1 = int(np.ceil(t1 / P)) + 1 if self.waveform == "square" else 1
            out += [k * P + e for k in range(k0, k1) for e in edges]
        elif self.waveform == "table":
            out += self.table[:, 0].tolist()
        if np.any(self.G):
            out += [self.gradient_on, self.gradient_on + self.rise_time]
        return sorted({float(b) for b in out if t0 < b <= t1})

    @property
    def amplitude(self) -> float:
        """The largest |B| of the uniform part (T): B, or the table's largest row."""
        if self.table is not None:
            return float(np.max(np.linalg.norm(self.table[:, 1:], axis=1)))
        return abs(self.B)

    def to_dict(self) -> dict:
        """The program in SI, with units named (for run records)."""
        return {"waveform": self.waveform, "B_T": self.B, "direction": self.direction.tolist(),
                "period_s": self.period, "duty": self.duty, "rise_time_s": self.rise_time,
                "phase_rad": self.phase, "axis": None if self.axis is None else self.axis.tolist(),
                "table_s_T": None if self.table is None else self.table.tolist(),
                "gradient_T_per_m": self.G.tolist(), "gradient_on_s": self.gradient_on,
                "origin_m": self.origin.tolist(), "sources": [repr(s) for s in self.sources]}

    def __repr__(self):
        return f"FieldProgram({self.waveform}, B={self.B:.6g} T, direction={self.direction.tolist()})"


def _table(rows):
    if rows is None:
        fail("table", "rows (t, Bx, By, Bz) for waveform='table'", rows)
    dims = ("time", "magnetic_flux_density", "magnetic_flux_density", "magnetic_flux_density")
    out = []
    for i, row in enumerate(rows):
        if not isinstance(row, (list, tuple, np.ndarray)) or len(row) != 4:
            fail(f"table[{i}]", "a row (t, Bx, By, Bz)", row)
        out.append([float(to_si(v, d, f"table[{i}][{k}]")) for k, (v, d) in enumerate(zip(row, dims))])
    T = np.array(out, float).reshape(-1, 4)
    if T.shape[0] < 1:
        fail("table", "at least one row", rows)
    if np.any(np.diff(T[:, 0]) <= 0):
        fail("table", "rows with strictly increasing times", T[:, 0].tolist())
    return T


def _gradient(gradient, axis):
    if gradient is None:
        return np.zeros((3, 3))
    if isinstance(gradient, (str, int, float, np.floating, np.integer)):
        return GradientField.axial(0.0, (1.0, 0.0, 0.0), gradient, axis).G
    return GradientField(0.0, (1.0, 0.0, 0.0), gradient).G
