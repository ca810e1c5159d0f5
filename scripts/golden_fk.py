#!/usr/bin/env python3
"""Golden forward-kinematics values of the nominal iiwa 7 R800, at 50 significant digits.

An implementation independent of the Rust code (mpmath, from the MDH definition), used to
produce the golden flange poses in tests/kinematics.rs. Run: python3 scripts/golden_fk.py
"""
from mpmath import mp, mpf, cos, sin, pi, matrix

mp.dps = 50

# [alpha_{i-1}, a_{i-1}, theta_i, d_i]; Craig's modified DH.
MDH = [
    (0, 0, 0, 340),
    (-pi / 2, 0, 0, 0),
    (pi / 2, 0, 0, 400),
    (pi / 2, 0, 0, 0),
    (-pi / 2, 0, 0, 400),
    (-pi / 2, 0, 0, 0),
    (pi / 2, 0, 0, 126),
]


def link(alpha, a, theta, d):
    ca, sa, ct, st = cos(alpha), sin(alpha), cos(theta), sin(theta)
    return matrix([
        [ct, -st, 0, a],
        [st * ca, ct * ca, -sa, -sa * d],
        [st * sa, ct * sa, ca, ca * d],
        [0, 0, 0, 1],
    ])


def flange(q):
    t = matrix([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    for (alpha, a, theta, d), qi in zip(MDH, q):
        t = t * link(alpha, a, theta + qi, d)
    return t


CASES = {
    "zero": [0] * 7,
    "degrees_10_to_70": [mpf(10 * (i + 1)) * pi / 180 for i in range(7)],
    "mixed": [mpf(x) for x in ("0.5", "-1.2", "2.1", "-1.9", "0.3", "1.7", "-2.9")],
}

for name, q in CASES.items():
    t = flange(q)
    print(name)
    for r in range(3):
        print("  [" + ", ".join(mp.nstr(t[r, c], 20) for c in range(4)) + "],")
