#!/usr/bin/env python3
"""Coefficients of the sine polynomial in src/model/trig.rs.

sin(r) = r + r^3 P(r^2) on |r| <= pi/4, with P a near-minimax (Chebyshev) fit of
(sin(sqrt u)/sqrt u - 1)/u on [0, (pi/4)^2]. Degree 5 keeps the error under 1e-17.
Run: python3 scripts/trig_coefficients.py (needs mpmath).
"""
from mpmath import mp, mpf, sin, sqrt, pi, chebyfit

mp.dps = 50
U = (pi / 4) ** 2


def p(u):
    if u == 0:
        return mpf(-1) / 6
    r = sqrt(u)
    return (sin(r) / r - 1) / u


coefficients, error = chebyfit(p, [0, U], 6, error=True)
print("max error of sin on |r| <= pi/4:", mp.nstr(error * (pi / 4) ** 3, 5))
print("highest power first:")
for c in coefficients:
    print(f"    {float(c)!r},")
