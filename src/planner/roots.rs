//! The real roots of a polynomial of low degree inside an interval.
//!
//! The closed forms of the position interface ([`super::peak`]) end in
//! polynomials of degree up to six whose roots must all be found inside a known interval, a
//! touching (double) root included, without allocation. Between two neighbouring roots of the
//! derivative a polynomial is monotonic, so the derivative's roots (found the same way, one
//! degree lower) cut the interval into pieces with at most one root each, narrowed by Newton
//! steps kept inside the piece's bracket. A closed-form quartic (Ferrari) loses digits on
//! exactly the nearly double roots that matter here (a profile that just reaches its target);
//! this way every root is found to the float resolution and no case is special. A bound from
//! the Taylor coefficients about the interval's middle rules most intervals out before any of
//! that, and Descartes' rule of signs on the interval (and on its halves) tells most of the
//! rest, which have one simple root or none, without the derivative's roots; where its signs
//! cannot be read through the rounding (a root at an end, nearly double roots) the
//! derivative's roots decide.

use arrayvec::ArrayVec;

/// Highest degree handled.
pub const MAX_DEGREE: usize = 6;

/// The roots found, ascending.
pub type Roots = ArrayVec<f64, MAX_DEGREE>;

/// Every real root of `c[0] + c[1] x + ... + c[n] x^n` in `[lo, hi]`, ascending: the sign
/// changes, and the local extrema whose value is zero to the rounding (a double root).
/// Trailing zero coefficients lower the degree; a zero polynomial has no roots reported.
pub fn roots_in(coefficients: &[f64], lo: f64, hi: f64) -> Roots {
    roots_wanted_in(coefficients, lo, hi, &|_, _| true)
}

/// [`roots_in`], but a simple root isolated in an interval `[a, b]` (one sign change of the
/// polynomial there, and no other root) is narrowed and reported only if `wanted(a, b)`: where
/// the polynomial is a product and only one factor's roots are of use, that factor's sign at
/// `a` and `b` tells, and the others cost nothing more. Roots at an end, double roots and
/// those of a quadratic are always reported.
pub fn roots_wanted_in(
    coefficients: &[f64],
    lo: f64,
    hi: f64,
    wanted: &impl Fn(f64, f64) -> bool,
) -> Roots {
    let mut degree = coefficients.len().min(MAX_DEGREE + 1);
    while degree > 0 && coefficients[degree - 1] == 0.0 {
        degree -= 1;
    }
    let c = &coefficients[..degree];
    let mut roots = Roots::new();
    if c.len() < 2 || lo.partial_cmp(&hi).is_none_or(|order| order.is_gt()) {
        return roots;
    }
    if c.len() == 2 {
        let root = -c[0] / c[1];
        if root >= lo && root <= hi {
            roots.push(root);
        }
        return roots;
    }
    if has_no_root(c, lo, hi) {
        return roots;
    }
    if c.len() == 3 {
        for root in quadratic(c) {
            if root >= lo && root <= hi && roots.last().is_none_or(|&last| root > last) {
                roots.push(root);
            }
        }
        return roots;
    }
    let mut derivative = [0.0; MAX_DEGREE];
    for (k, slot) in derivative.iter_mut().enumerate().take(c.len() - 1) {
        *slot = (k + 1) as f64 * c[k + 1];
    }
    isolated(
        c,
        &derivative[..c.len() - 1],
        (lo, hi),
        0,
        wanted,
        &mut roots,
    );
    roots
}

/// How often an interval is halved for Descartes' rule before its roots are isolated by the
/// derivative's.
const MAX_HALVINGS: u32 = 2;

/// Appends the roots of `c` (degree 3 or more) in `[lo, hi]` to `roots`, ascending. Most
/// intervals have one simple root or none, which Descartes' rule of signs tells without the
/// derivative's roots; two sign variations (two roots or none) are halved, a few times. The
/// rest, and any interval whose rule cannot be read through the rounding (a root at an end),
/// are cut at the derivative's roots into monotonic pieces.
fn isolated(
    c: &[f64],
    derivative: &[f64],
    (lo, hi): (f64, f64),
    halvings: u32,
    wanted: &impl Fn(f64, f64) -> bool,
    roots: &mut Roots,
) {
    match sign_variations(c, lo, hi) {
        Some(0) => return,
        Some(1) => {
            let (value_lo, value_hi) = (evaluate(c, lo), evaluate(c, hi));
            if value_lo != 0.0 && value_hi != 0.0 && value_lo.signum() != value_hi.signum() {
                if wanted(lo, hi) {
                    push(bracketed(c, (lo, value_lo), (hi, value_hi)), roots);
                }
                return;
            }
        }
        Some(_) if halvings < MAX_HALVINGS => {
            let middle = 0.5 * (lo + hi);
            isolated(c, derivative, (lo, middle), halvings + 1, wanted, roots);
            isolated(c, derivative, (middle, hi), halvings + 1, wanted, roots);
            return;
        }
        _ => {}
    }
    let critical = roots_in(derivative, lo, hi);
    let (mut left, mut value_left) = (lo, evaluate(c, lo));
    if value_left == 0.0 {
        push(lo, roots);
    }
    for (index, right) in critical.iter().copied().chain([hi]).enumerate() {
        let value_right = evaluate(c, right);
        if value_left != 0.0 && value_right != 0.0 && value_left.signum() != value_right.signum() {
            if wanted(left, right) {
                push(
                    bracketed(c, (left, value_left), (right, value_right)),
                    roots,
                );
            }
        } else if value_right == 0.0
            || (index < critical.len() && value_right.abs() <= rounding(c, right))
        {
            push(right, roots);
        }
        (left, value_left) = (right, value_right);
    }
}

/// Appends `root` if it lies above the last one (a root at the border of two pieces is found
/// by both).
fn push(root: f64, roots: &mut Roots) {
    if roots.last().is_none_or(|&last| root > last) && !roots.is_full() {
        roots.push(root);
    }
}

/// The real roots of `c[0] + c[1] x + c[2] x^2` (`c[2]` not zero), ascending, each from the
/// form that does not cancel; a discriminant below zero by no more than its rounding is a
/// double root.
fn quadratic(c: &[f64]) -> ArrayVec<f64, 2> {
    let (a, b, k) = (c[2], c[1], c[0]);
    let discriminant = b * b - 4.0 * a * k;
    let mut roots = ArrayVec::new();
    if discriminant < -16.0 * f64::EPSILON * (b * b + (4.0 * a * k).abs()) {
        return roots;
    }
    let root = discriminant.max(0.0).sqrt();
    let q = -0.5 * (b + if b >= 0.0 { root } else { -root });
    if q == 0.0 {
        roots.push(0.0);
        return roots;
    }
    let (x0, x1) = (q / a, k / q);
    roots.push(x0.min(x1));
    if x1 != x0 {
        roots.push(x0.max(x1));
    }
    roots
}

/// Whether the polynomial is bounded away from zero on `[lo, hi]` ([`taylor_reach`], with the
/// rounding of the middle's value added). Most shapes' polynomials have no root where their
/// profiles exist; this spares them the derivative's roots.
fn has_no_root(c: &[f64], lo: f64, hi: f64) -> bool {
    let (middle, reach) = taylor_reach(c, lo, hi);
    middle.abs() - rounding(c, 0.5 * (lo + hi)) > reach * (1.0 + 1e-12)
}

/// Bounds of the polynomial's values on `[lo, hi]`: about the interval's middle `m`, with
/// half-width `h`, `p(m + y) = b0 + b1 y + ...`, so every value lies within
/// `|b1| h + |b2| h^2 + ...` of `b0`. Returns `b0` and that reach.
pub fn taylor_reach(c: &[f64], lo: f64, hi: f64) -> (f64, f64) {
    // Of a fixed length, the loops unroll.
    match c.len() {
        1 => (c[0], 0.0),
        2 => taylor_reach_of::<2>(c, lo, hi),
        3 => taylor_reach_of::<3>(c, lo, hi),
        4 => taylor_reach_of::<4>(c, lo, hi),
        5 => taylor_reach_of::<5>(c, lo, hi),
        6 => taylor_reach_of::<6>(c, lo, hi),
        7 => taylor_reach_of::<7>(c, lo, hi),
        // No polynomial here is longer (`MAX_DEGREE`), or empty: nothing is ruled out.
        _ => (0.0, f64::INFINITY),
    }
}

/// [`taylor_reach`] for `N` coefficients.
fn taylor_reach_of<const N: usize>(c: &[f64], lo: f64, hi: f64) -> (f64, f64) {
    let (middle, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
    let mut b = [0.0; N];
    b.copy_from_slice(&c[..N]);
    let n = N - 1;
    // Taylor shift by `middle`: repeated synthetic division.
    for i in 0..n {
        for k in (i..n).rev() {
            b[k] += middle * b[k + 1];
        }
    }
    let mut reach = 0.0;
    let mut power = 1.0;
    for &coefficient in &b[1..=n] {
        power *= half;
        reach += coefficient.abs() * power;
    }
    (b[0], reach)
}

/// The sign variations of the coefficients of `(1 + t)^n p((lo + hi t) / (1 + t))`, which
/// bound the number of roots of `p` in `(lo, hi)` and have its parity (Descartes' rule of
/// signs: none means no root, one means exactly one, simple); `None` where a coefficient is
/// too near zero for its sign to be told from the rounding (a root at an end, say), and the
/// caller must isolate the roots itself.
fn sign_variations(c: &[f64], lo: f64, hi: f64) -> Option<usize> {
    // Of a fixed length, the loops unroll: this runs several times for every polynomial.
    match c.len() {
        2 => sign_variations_of::<2>(c, lo, hi),
        3 => sign_variations_of::<3>(c, lo, hi),
        4 => sign_variations_of::<4>(c, lo, hi),
        5 => sign_variations_of::<5>(c, lo, hi),
        6 => sign_variations_of::<6>(c, lo, hi),
        7 => sign_variations_of::<7>(c, lo, hi),
        _ => None,
    }
}

/// [`sign_variations`] for `N` coefficients (degree `N - 1`).
fn sign_variations_of<const N: usize>(c: &[f64], lo: f64, hi: f64) -> Option<usize> {
    let n = N - 1;
    // The transform alongside the same one of the magnitudes, which bounds its rounding.
    let mut b = [0.0; N];
    let mut size = [0.0; N];
    for k in 0..N {
        (b[k], size[k]) = (c[k], c[k].abs());
    }
    // p(lo + (hi - lo) y): a Taylor shift by lo, then a scaling.
    let lo_size = lo.abs();
    for i in 0..n {
        for k in (i..n).rev() {
            b[k] += lo * b[k + 1];
            size[k] += lo_size * size[k + 1];
        }
    }
    let width = hi - lo;
    let mut power = 1.0;
    for k in 0..N {
        b[k] *= power;
        size[k] *= power;
        power *= width;
    }
    // y = 1 / (1 + t): the coefficients reversed, then a Taylor shift by 1.
    b.reverse();
    size.reverse();
    for i in 0..n {
        for k in (i..n).rev() {
            b[k] += b[k + 1];
            size[k] += size[k + 1];
        }
    }
    let tolerance = 8.0 * N as f64 * f64::EPSILON;
    let mut variations = 0;
    let mut unreadable = false;
    for k in 0..N {
        unreadable |= b[k].abs() <= tolerance * size[k];
        if k > 0 && (b[k] < 0.0) != (b[k - 1] < 0.0) {
            variations += 1;
        }
    }
    (!unreadable).then_some(variations)
}

/// Adds `scale` times the product of the polynomials `a` and `b` to `sum` (all lowest order
/// first; `sum` at least as long as the product).
pub fn add_product(sum: &mut [f64], a: &[f64], b: &[f64], scale: f64) {
    for (i, &x) in a.iter().enumerate() {
        for (k, &y) in b.iter().enumerate() {
            sum[i + k] += scale * x * y;
        }
    }
}

/// The polynomial's value at `x` (Horner).
pub fn evaluate(c: &[f64], x: f64) -> f64 {
    c.iter().rev().fold(0.0, |sum, &k| sum * x + k)
}

/// The size of the rounding error of [`evaluate`] at `x`: a value this small is zero.
fn rounding(c: &[f64], x: f64) -> f64 {
    let magnitude = c.iter().rev().fold(0.0, |sum, &k| sum * x.abs() + k.abs());
    16.0 * f64::EPSILON * magnitude
}

/// The root of a polynomial monotonic on `[a, b]`, whose values at the ends differ in sign:
/// Newton steps from the secant's estimate, each kept inside the bracket that shrinks around
/// the root (a secant step of the bracket where Newton's would leave it, bisection where that
/// would too), until a step is at the float resolution of the interval's scale (a root at zero
/// needs no digits below that).
fn bracketed(c: &[f64], a: (f64, f64), b: (f64, f64)) -> f64 {
    // Of a fixed length, the loops unroll: Newton's steps are most of the root finder's work.
    match c.len() {
        2 => bracketed_of::<2>(c, a, b),
        3 => bracketed_of::<3>(c, a, b),
        4 => bracketed_of::<4>(c, a, b),
        5 => bracketed_of::<5>(c, a, b),
        6 => bracketed_of::<6>(c, a, b),
        7 => bracketed_of::<7>(c, a, b),
        // Not a polynomial `roots_in` passes on (its degree is capped).
        _ => 0.5 * (a.0 + b.0),
    }
}

/// The value and the slope of `c` at `x` (Horner, both in one pass).
fn value_and_slope<const N: usize>(c: &[f64; N], x: f64) -> (f64, f64) {
    let (mut value, mut slope) = (c[N - 1], 0.0);
    for k in (0..N - 1).rev() {
        slope = slope * x + value;
        value = value * x + c[k];
    }
    (value, slope)
}

/// [`bracketed`] for `N` coefficients.
fn bracketed_of<const N: usize>(
    coefficients: &[f64],
    (a, value_a): (f64, f64),
    (b, value_b): (f64, f64),
) -> f64 {
    let mut c = [0.0; N];
    c.copy_from_slice(&coefficients[..N]);
    // `low` has the negative value, `high` the positive one.
    let ((mut low, mut value_low), (mut high, mut value_high)) = if value_a < 0.0 {
        ((a, value_a), (b, value_b))
    } else {
        ((b, value_b), (a, value_a))
    };
    let resolution = 4.0 * f64::EPSILON * a.abs().max(b.abs());
    let inside = |x: f64, low: f64, high: f64| x > low.min(high) && x < low.max(high);
    let secant = |low: f64, value_low: f64, high: f64, value_high: f64| {
        let x = low - value_low * (high - low) / (value_high - value_low);
        if inside(x, low, high) {
            x
        } else {
            0.5 * (low + high)
        }
    };
    let mut x = secant(low, value_low, high, value_high);
    let mut fell_back = false;
    // The bracket's width when it last halved, and the steps since: Newton's steps from the
    // flat end of a wide bracket can leap to the far end and back, each accepted, while the
    // bracket barely shrinks (a root at 0.25 in [0, 300], found at 3e-5 after the budget ran
    // out). Two steps without a halving, and the next is a bisection.
    let mut halved_at = (high - low).abs();
    let mut steps_since_halved = 0;
    for _ in 0..100 {
        let (value, slope) = value_and_slope(&c, x);
        if value == 0.0 {
            return x;
        }
        if value < 0.0 {
            (low, value_low) = (x, value);
        } else {
            (high, value_high) = (x, value);
        }
        let width = (high - low).abs();
        if width <= 0.5 * halved_at {
            (halved_at, steps_since_halved) = (width, 0);
        } else {
            steps_since_halved += 1;
        }
        let newton = x - value / slope;
        // Newton's steps shrink quadratically: one at the resolution is the last (and may
        // round onto the end of the bracket that `x` has just become).
        if (newton - x).abs() <= resolution.max(2.0 * f64::EPSILON * x.abs()) {
            return if inside(newton, low, high) { newton } else { x };
        }
        if steps_since_halved >= 2 {
            if width <= resolution.max(2.0 * f64::EPSILON * x.abs()) {
                return x;
            }
            (x, fell_back) = (0.5 * (low + high), false);
        } else if inside(newton, low, high) {
            (x, fell_back) = (newton, false);
        } else {
            if (high - low).abs() <= resolution.max(2.0 * f64::EPSILON * x.abs()) {
                return x;
            }
            // The secant can creep along one end: bisection every second time.
            x = if fell_back {
                0.5 * (low + high)
            } else {
                secant(low, value_low, high, value_high)
            };
            fell_back = !fell_back;
        }
    }
    x
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_root_near_the_flat_end_of_a_wide_bracket_is_found() {
        // From a position problem whose limits lie far beyond its motion: Newton's steps from
        // near 0 leapt to the far end and back until the budget ran out.
        let c = [
            9.734399984188447e-4,
            -3.3695999999999995e-6,
            2.4024999999999992e-8,
            -0.0624,
            1.55e-4,
        ];
        for hi in [1e3, 1e6, 1e9, 1e12] {
            let roots = roots_in(&c, 0.0, hi);
            assert_eq!(roots.len(), 2, "{hi:e}: {roots:?}");
            assert!(
                (roots[0] - 0.249_846_366_941_87).abs() < 1e-12,
                "{hi:e}: {roots:?}"
            );
            assert!(
                (roots[1] / 402.580_644_814_15 - 1.0).abs() < 1e-12,
                "{hi:e}: {roots:?}"
            );
        }
    }

    use super::*;
    use proptest::prelude::*;

    /// The coefficients of the product of `(x - root)` over `roots`, times `scale`.
    fn from_roots(roots: &[f64], scale: f64) -> ArrayVec<f64, 7> {
        let mut c: ArrayVec<f64, 7> = [scale].into_iter().collect();
        for &root in roots {
            c.push(0.0);
            for k in (0..c.len()).rev() {
                let lower = if k > 0 { c[k - 1] } else { 0.0 };
                c[k] = lower - root * c[k];
            }
        }
        c
    }

    #[test]
    fn a_double_root_is_found_once() {
        // (x - 1)^2 (x + 2) (x - 3)
        let c = from_roots(&[1.0, 1.0, -2.0, 3.0], 1.0);
        let roots = roots_in(&c, -10.0, 10.0);
        assert_eq!(roots.len(), 3, "{roots:?}");
        assert!((roots[0] + 2.0).abs() < 1e-14);
        assert!((roots[1] - 1.0).abs() < 1e-7);
        assert!((roots[2] - 3.0).abs() < 1e-14);
    }

    #[test]
    fn only_the_roots_inside_the_interval_are_reported() {
        let c = from_roots(&[-3.0, -1.0, 0.5, 2.0, 4.0, 7.0], -2.5);
        let roots = roots_in(&c, -1.5, 3.0);
        assert_eq!(roots.as_slice(), &[-1.0, 0.5, 2.0]);
        assert!(roots_in(&c, 2.5, 3.5).is_empty());
        // An end on a root counts.
        assert_eq!(roots_in(&c, 4.0, 5.0).as_slice(), &[4.0]);
    }

    #[test]
    fn a_polynomial_away_from_zero_has_no_root_reported_and_one_near_zero_does() {
        // (x - 1)(x - 2)(x + 3): no root in [1.2, 1.8]; the bound rules it out.
        let c = from_roots(&[1.0, 2.0, -3.0], 1.0);
        assert!(has_no_root(&c, 1.2, 1.8));
        assert!(roots_in(&c, 1.2, 1.8).is_empty());
        assert!(!has_no_root(&c, 0.9, 1.1));
        // A root at an end is never ruled out.
        assert!(!has_no_root(&c, 2.0, 2.5));
        assert_eq!(roots_in(&c, 2.0, 2.5).as_slice(), &[2.0]);
    }

    #[test]
    fn descartes_rule_counts_the_roots_in_an_interval_or_says_it_cannot() {
        let c = from_roots(&[-3.0, -1.0, 0.5, 2.0, 4.0, 7.0], -2.5);
        assert_eq!(sign_variations(&c, 1.0, 1.5), Some(0));
        assert_eq!(sign_variations(&c, 0.0, 1.0), Some(1));
        // Two roots: two variations (or more, never fewer); halving tells them apart.
        assert!(sign_variations(&c, 0.0, 3.0).is_some_and(|v| v >= 2 && v % 2 == 0));
        assert_eq!(sign_variations(&c, 0.0, 1.5), Some(1));
        assert_eq!(sign_variations(&c, 1.5, 3.0), Some(1));
        // A root at an end: the sign of the end's coefficient is rounding.
        assert_eq!(sign_variations(&c, 2.0, 3.0), None);
        // A double root inside: never one variation or none.
        let double = from_roots(&[0.4, 0.4, 3.0], 1.0);
        assert!(sign_variations(&double, 0.0, 1.0).is_none_or(|v| v >= 2));
        // Found to the resolution of a double root (the square root of the rounding): once,
        // or as the two roots rounding splits it into.
        let found = roots_in(&double, 0.0, 1.0);
        assert!(
            !found.is_empty() && found.iter().all(|r| (r - 0.4).abs() < 1e-7),
            "{found:?}"
        );
    }

    #[test]
    fn only_the_wanted_simple_roots_are_reported() {
        let c = from_roots(&[-3.0, -1.0, 0.5, 2.0, 4.0, 7.0], -2.5);
        // As a product's factor would: only the intervals around 0.5 and 4 are wanted.
        let wanted = |a: f64, b: f64| (a <= 0.5 && b >= 0.5) || (a <= 4.0 && b >= 4.0);
        let found = roots_wanted_in(&c, -5.0, 10.0, &wanted);
        assert_eq!(found.len(), 2, "{found:?}");
        assert!((found[0] - 0.5).abs() < 1e-12 && (found[1] - 4.0).abs() < 1e-12);
        assert_eq!(roots_in(&c, -5.0, 10.0).len(), 6);
    }

    #[test]
    fn lower_degrees_and_the_zero_polynomial() {
        assert_eq!(
            roots_in(&[2.0, -3.0, 1.0], 0.0, 5.0).as_slice(),
            &[1.0, 2.0]
        );
        assert_eq!(roots_in(&[1.0, -2.0, 1.0], 0.0, 5.0).as_slice(), &[1.0]);
        assert_eq!(
            roots_in(&[0.0, -2.0, 1.0], -1.0, 5.0).as_slice(),
            &[0.0, 2.0]
        );
        assert_eq!(
            roots_in(&[-2.0, 1.0, 0.0, 0.0], -5.0, 5.0).as_slice(),
            &[2.0]
        );
        assert!(roots_in(&[0.0, 0.0], -1.0, 1.0).is_empty());
        assert!(roots_in(&[1.0], -1.0, 1.0).is_empty());
        assert!(roots_in(&[1.0, 0.0, 1.0], -5.0, 5.0).is_empty());
        assert!(roots_in(&[-1.0, 1.0], f64::NAN, 5.0).is_empty());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]
        #[test]
        fn every_simple_root_is_found(
            mut roots in proptest::collection::vec(-100.0..100.0f64, 1..=6),
            scale in prop_oneof![-1e6..-1e-6f64, 1e-6..1e6f64],
        ) {
            roots.sort_by(f64::total_cmp);
            // Roots closer than this are double roots to the rounding: the other test's case.
            prop_assume!(roots.windows(2).all(|w| w[1] - w[0] > 1e-3));
            let c = from_roots(&roots, scale);
            let found = roots_in(&c, -101.0, 101.0);
            prop_assert_eq!(found.len(), roots.len(), "{:?} for {:?}", found, roots);
            // As near as the rounding of the coefficients lets any method come: the value's
            // rounding error over the slope, with a margin.
            let mut derivative = [0.0; MAX_DEGREE];
            for k in 0..c.len() - 1 {
                derivative[k] = (k + 1) as f64 * c[k + 1];
            }
            for (found, root) in found.iter().zip(&roots) {
                let slope = evaluate(&derivative[..c.len() - 1], *root).abs();
                let conditioning = rounding(&c, *root) / slope;
                prop_assert!(
                    // The resolution of the interval's scale, 101, is the floor.
                    (found - root).abs() <= 1e-14 * root.abs() + 64.0 * conditioning + 1e-13,
                    "{} for {} (conditioning {})", found, root, conditioning
                );
            }
        }
    }
}
