#!/usr/bin/env python3
"""The coefficients of the planner's closed forms (src/planner/peak.rs), derived.

Each profile shape is a list of constant-jerk phases whose durations are written in one
unknown; integrating them symbolically gives the position reached as a polynomial in it. The
planner keeps only the short high coefficients in the code and takes each constant term from
the same phases integrated numerically at the unknown's zero; its unit tests check every
polynomial against the integrated phases at random points. Run this to see (or extend) the
derivation: `python3 scripts/derive_closed_forms.py` (needs sympy; nothing in the build or
the tests uses it).

Frames as in the code: the first part of a profile through a peak raises the velocity (+J then
-J), `tau` is the sign of the second part's first jerk. `T` is a prescribed duration filled by a
cruise at the peak. (The profiles that begin or end with a jerk arc are the same polynomials at
a formally negative peak: nothing more to derive.)
"""

from sympy import Poly, expand, factor, solve, symbols

J, a0, v0, af, vf, D, s, q, A1, A2, vp, T = symbols(
    "J a0 v0 af vf D s q A1 A2 vp T"
)
tau = symbols("tau")


def after(state, jerk, duration):
    position, velocity, acceleration = state
    return (
        position + velocity * duration + acceleration * duration**2 / 2 + jerk * duration**3 / 6,
        velocity + acceleration * duration + jerk * duration**2 / 2,
        acceleration + jerk * duration,
    )


def integrate(phases):
    state = (0, v0, a0)
    for jerk, duration in phases:
        state = after(state, jerk, duration)
    return [expand(x) for x in state]


def reduce_tau(expression):
    """tau is +1 or -1: its square is 1."""
    expression = expand(expression)
    return expand(expression.subs(tau**4, 1).subs(tau**3, tau).subs(tau**2, 1))


def show(name, expression, variable):
    polynomial = Poly(reduce_tau(expression), variable)
    print(f"{name}: degree {polynomial.degree()} in {variable}")
    for k, coefficient in enumerate(polynomial.all_coeffs()):
        print(f"    {variable}^{polynomial.degree() - k}: {factor(reduce_tau(coefficient))}")


def even_odd(position_error, root, square):
    """The error E + root O once root^2 = square: (E, O)."""
    coefficients = Poly(position_error, root).all_coeffs()[::-1]
    even = sum(c * square ** (k // 2) for k, c in enumerate(coefficients) if k % 2 == 0)
    odd = sum(c * square ** (k // 2) for k, c in enumerate(coefficients) if k % 2 == 1)
    return reduce_tau(even), reduce_tau(odd)


def through_peak(duration):
    """peak.rs: the four shapes of a profile through a peak, without or with a filling cruise."""
    label = "with a cruise filling T" if duration else "without a cruise"
    print(f"== through a peak, {label}")
    from_first = v0 + (s**2 - a0**2 / 2) / J
    from_second = vf - tau * (q**2 - af**2 / 2) / J

    def cruise(first, second):
        return [(0, T - sum(d for _, d in first) - sum(d for _, d in second))] if duration else []

    def unlimited_first(peak):
        return [(J, (peak - a0) / J), (-J, peak / J)]

    def limited_first(velocity):
        plateau = ((velocity - v0) - (A1**2 - a0**2 / 2) / J) / A1
        return [(J, (A1 - a0) / J), (0, plateau), (-J, A1 / J)]

    def unlimited_second(peak):
        return [(tau * J, peak / J), (-tau * J, (peak - tau * af) / J)]

    def limited_second(velocity):
        plateau = (tau * (vf - velocity) - (A2**2 - af**2 / 2) / J) / A2
        return [(tau * J, A2 / J), (0, plateau), (-tau * J, (A2 - tau * af) / J)]

    first, second = unlimited_first(s), unlimited_second(q)
    position, velocity, _ = integrate(first + cruise(first, second) + second)
    square = solve((velocity - vf).subs(q**2, symbols("Q")), symbols("Q"))[0]
    print(f"neither at a limit: q^2 = {factor(reduce_tau(square))}")
    even, odd = even_odd(expand(position - D), q, square)
    show("  E (times J^2)", even * J**2, s)
    show("  O (times J^2)", odd * J**2, s)
    first, second = limited_first(from_second), unlimited_second(q)
    position, _, _ = integrate(first + cruise(first, second) + second)
    show("first at its limit (times J^2)", (position - D) * J**2, q)
    first, second = unlimited_first(s), limited_second(from_first)
    position, _, _ = integrate(first + cruise(first, second) + second)
    show("second at its limit (times J^2)", (position - D) * J**2, s)
    first, second = limited_first(vp), limited_second(vp)
    position, _, _ = integrate(first + cruise(first, second) + second)
    show("both at their limits", position - D, vp)


if __name__ == "__main__":
    through_peak(duration=False)
    through_peak(duration=True)
