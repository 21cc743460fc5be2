"""The blend shape of the tracking planner: a command change smoothed into a rest-to-rest move.

A move of the command by 1 over `ramp` seconds (0: a step) becomes the ramp convolved with the
kernel `s'(t / blend) / blend`, where `s` is the smoothstep of degree 9

    s(x) = 126 x^5 - 420 x^6 + 540 x^7 - 315 x^8 + 70 x^9,   0 <= x <= 1,

(s(0) = 0, s(1) = 1, derivatives 1 to 4 zero at both ends; its peaks: |s'| 2.461, |s''| 9.372,
|s'''| 78.75, |s''''| 622.5). The result `phi(t)` rises from 0 at t = 0 to 1 at
t = ramp + blend and has four continuous derivatives everywhere, so the model inverse along it
(which needs the fourth derivative of the angles) is continuous. A step gives `s(t / blend)`;
a ramp gives the ramp delayed by blend/2 with rounded corners.

The pieces are computed in exact rational arithmetic and rounded once to floats, so that a
short ramp (ramp << blend, a near-cancellation in floats) is as accurate as a long one.
"""

from __future__ import annotations

from fractions import Fraction
from math import comb

import numpy as np

#: Coefficients of s(x), lowest power first.
SMOOTHSTEP = (0, 0, 0, 0, 0, 126, -420, 540, -315, 70)
DEGREE = 10  # of the pieces of a ramp (the integral of s); a step's pieces have degree 9

Poly = list[Fraction]


def _integral(c: Poly) -> Poly:
    return [Fraction(0)] + [ck / (k + 1) for k, ck in enumerate(c)]


def _shift(c: Poly, a: Fraction) -> Poly:
    """Coefficients (in y) of p(a + y), p given by c."""
    out = [Fraction(0)] * len(c)
    for k, ck in enumerate(c):
        if ck:
            for j in range(k + 1):
                out[j] += ck * comb(k, j) * a ** (k - j)
    return out


def _sub(a: Poly, b: Poly) -> Poly:
    n = max(len(a), len(b))
    a = a + [Fraction(0)] * (n - len(a))
    b = b + [Fraction(0)] * (n - len(b))
    return [x - y for x, y in zip(a, b, strict=True)]


_S = [Fraction(c) for c in SMOOTHSTEP]
_S1 = _integral(_S)  # S1(x) = integral of s from 0 to x; S1(1) = 1/2
_HALF = Fraction(1, 2)


def _J(x0: Fraction) -> Poly:
    """The integral of the unit smoothstep (0 before 0, S1 on [0, 1], x - 1/2 after) as a
    polynomial in y = x - x0 on a piece that starts at x0 (no regime change inside it)."""
    if x0 < 0:
        return [Fraction(0)]
    if x0 < 1:
        return _shift(_S1, x0)
    return [x0 - _HALF, Fraction(1)]


def pieces(ramp: float, blend: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """The shape `phi` of a unit move: breakpoints (s, from the move's start; the first 0, the
    last ramp + blend) and, per piece between them, the coefficients (lowest power first) of the
    polynomial in w = t - breakpoint (w in s). phi = 0 before the first breakpoint and 1 after
    the last."""
    T = Fraction(blend)
    if ramp == 0.0:
        coeffs = [float(c / T ** k) for k, c in enumerate(_S)]
        return np.array([0.0, blend]), [np.array(coeffs)]
    d = Fraction(ramp) / T  # ramp in units of the blend
    xs = sorted({Fraction(0), d, Fraction(1), 1 + d})
    out: list[np.ndarray] = []
    for x0 in xs[:-1]:
        c = [ck / d for ck in _sub(_J(x0), _J(x0 - d))]  # (J(x) - J(x - d)) / d
        out.append(np.array([float(ck / T ** k) for k, ck in enumerate(c)]))
    return np.array([float(x * T) for x in xs]), out
