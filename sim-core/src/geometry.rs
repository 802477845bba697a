//! Pure geometric queries: where a free orbit (a counter-clockwise circle of radius
//! R, or a straight line when R is infinite) first enters a unit disc, and where a
//! slide on one disc's boundary reaches a neighbouring disc (a corner).
//!
//! The first-contact test avoids angles and trigonometry. Writing the orbit point at
//! turning angle `phi` with `s' = 2R tan(phi/2)`, the squared distance condition
//! `|X - O|^2 = 1` becomes the quadratic
//! `A s'^2 - 2 a s' + c = 0`, with `q = O - X0`, `a = q.v`, `b = q.n`,
//! `c = |q|^2 - 1`, `A = 1 - b/R + c/(4R^2)`. Its roots are compared through the
//! *key* `-1/s'`, which increases strictly with the turning angle over one whole
//! turn (from -inf just after the start to +inf just before the end), so the first
//! obstacle hit is the one with the smallest key, found without a single `atan2`.
//! The root is taken in its cancellation-free form for either sign of `a`, which
//! keeps grazing incidence and tangencies accurate; an orbit that starts on a disc
//! boundary (the obstacle just left, or a roundoff contact) is handled with `c = 0`
//! exactly.

use crate::math::{Vec2, atan2};

/// A free orbit: start point, unit velocity and curvature `1/R` (zero for a line).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Orbit {
    pub start: Vec2,
    pub velocity: Vec2,
    /// `1/R`; `0` for a straight line.
    pub curvature: f64,
}

/// How the orbit relates to the disc being tested at its start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Approach {
    /// Any disc the swimmer did not just leave.
    Fresh,
    /// The disc the swimmer has just left: it starts exactly on its boundary, and the
    /// touching root at the start is not a collision.
    Departed,
}

impl Orbit {
    pub fn new(start: Vec2, velocity: Vec2, curvature: f64) -> Self {
        Self { start, velocity, curvature }
    }

    #[inline]
    pub fn radius(&self) -> f64 {
        1.0 / self.curvature
    }

    /// Centre of the circular orbit (meaningless for a line).
    #[inline]
    pub fn centre(&self) -> Vec2 {
        self.start + self.velocity.perp() * self.radius()
    }

    /// The key at which the orbit first enters the unit disc centred at `centre`
    /// within one turn (a line: ever), or `None` if it never does. Smaller keys are
    /// reached earlier; `-inf` means "at the start".
    #[inline]
    pub fn contact_key(&self, centre: Vec2, approach: Approach) -> Option<f64> {
        let key = self.contact_key_or_nan(centre, approach == Approach::Departed);
        if key.is_nan() { None } else { Some(key) }
    }

    /// [`Orbit::contact_key`] with NaN for `None`, for a finite `centre`, computed
    /// without a branch on the data: the flight search calls it for every nearby
    /// disc, and which case a disc falls in is unpredictable. Every choice is a
    /// select on a float comparison or arithmetic on 0 and 1 (exact), so the
    /// result has the bits of the case analysis it encodes.
    #[inline(always)]
    pub fn contact_key_or_nan(&self, centre: Vec2, departed: bool) -> f64 {
        let kappa = self.curvature;
        let q = centre - self.start;
        let a = q.dot(self.velocity);
        let b = q.dot(self.velocity.perp());
        // The start is on the boundary (the disc just left, or one it touches by
        // roundoff): c = 0 exactly.
        let c = q.norm2() - 1.0;
        let c = if c <= 0.0 { 0.0 } else { c } * f64::from(u8::from(!departed));
        let big_a = 1.0 - kappa * b + 0.25 * kappa * kappa * c;
        // On the boundary the roots are s' = 0 (here) and s' = 2a/A. Pointing into
        // the disc (a > 0): a contact now (-inf), unless it is the disc just left
        // (impossible for exit angles below pi/2; no contact, NaN: -inf with a
        // mantissa bit set). Tangent (a = 0): touches and leaves.
        let now = f64::from_bits(f64::NEG_INFINITY.to_bits() | (u64::from(departed) << 51));
        // Off it: the root without cancellation, -(a + sq)/c for a >= 0, else
        // -A/(a - sq). No real root (disc < 0) makes sq, and so the key, NaN. On
        // it (a < 0), -A/(2a). One division serves all three.
        let sq = discriminant(b, kappa, c).sqrt();
        let forward = a >= 0.0;
        let on_boundary = c == 0.0;
        let numerator = if forward { -(a + sq) } else { -big_a };
        let numerator = if on_boundary { -big_a } else { numerator };
        let denominator = if forward { c } else { a - sq };
        let denominator = if on_boundary { 2.0 * a } else { denominator };
        let key = numerator / denominator;
        let on_boundary_ahead = if a > 0.0 { now } else { f64::NAN };
        let on_boundary_key = if forward { on_boundary_ahead } else { key };
        let key = if on_boundary { on_boundary_key } else { key };
        // A line meets a disc only ahead (negative keys).
        if kappa == 0.0 && key >= 0.0 { f64::NAN } else { key }
    }

    /// [`Orbit::contact_key`] as the case analysis that `contact_key_or_nan` encodes
    /// without branches: the same bits, and less work where the branches repeat
    /// and are predicted (a tracer going round a cage).
    #[inline(always)]
    pub fn contact_key_by_cases(&self, centre: Vec2, approach: Approach) -> Option<f64> {
        let kappa = self.curvature;
        let q = centre - self.start;
        let a = q.dot(self.velocity);
        let b = q.dot(self.velocity.perp());
        let mut c = q.norm2() - 1.0;
        if approach == Approach::Departed || c <= 0.0 {
            c = 0.0;
        }
        let big_a = 1.0 - kappa * b + 0.25 * kappa * kappa * c;
        if c == 0.0 {
            // On the boundary: the roots are s' = 0 (here) and s' = 2a/A.
            if a > 0.0 {
                // Pointing into the disc: a contact now, unless it is the disc just
                // left (impossible for exit angles below pi/2; treated as no contact).
                return match approach {
                    Approach::Fresh => Some(f64::NEG_INFINITY),
                    Approach::Departed => None,
                };
            }
            if a == 0.0 {
                return None; // tangent: touches and leaves
            }
            let key = -big_a / (2.0 * a);
            return if kappa == 0.0 && key >= 0.0 { None } else { Some(key) };
        }
        let disc = discriminant(b, kappa, c);
        if disc < 0.0 {
            return None;
        }
        let sq = disc.sqrt();
        let key = if a >= 0.0 { -(a + sq) / c } else { -big_a / (a - sq) };
        if kappa == 0.0 && key >= 0.0 { None } else { Some(key) }
    }

    /// Arc length (= time at unit speed) from the start to the point with this key.
    #[inline]
    pub fn arc_length_at_key(&self, key: f64) -> f64 {
        if self.curvature == 0.0 {
            -1.0 / key
        } else {
            let r = self.radius();
            2.0 * r * atan2(1.0, -2.0 * r * key)
        }
    }

    /// Position and velocity at the point with this key, computed algebraically
    /// (no trigonometry): with `k = cot(phi/2) = -2R key`, the chord is
    /// `(2R / (1 + k^2)) (k v + n)`.
    #[inline]
    pub fn state_at_key(&self, key: f64) -> (Vec2, Vec2) {
        if key == f64::NEG_INFINITY {
            return (self.start, self.velocity);
        }
        if self.curvature == 0.0 {
            return (self.start + self.velocity * (-1.0 / key), self.velocity);
        }
        let r = self.radius();
        let k = -2.0 * r * key;
        let inv = 1.0 / (1.0 + k * k);
        let n = self.velocity.perp();
        let pos = self.start + (self.velocity * (k * 2.0 * r * inv) + n * (2.0 * r * inv));
        // cos(phi) = (k^2 - 1)/(k^2 + 1), sin(phi) = 2k/(k^2 + 1)
        let (c, s) = ((k * k - 1.0) * inv, 2.0 * k * inv);
        let vel = self.velocity.rotate(c, s).normalized();
        (pos, vel)
    }

    /// Position after arc length `s` (any `s`, including many turns: the chord form
    /// `X0 + 2R sin(s/2R) rot(v, s/2R)` keeps it exact on the circle).
    #[inline]
    pub fn position(&self, s: f64) -> Vec2 {
        if self.curvature == 0.0 {
            return self.start + self.velocity * s;
        }
        let r = self.radius();
        let half = 0.5 * s * self.curvature;
        let (sh, ch) = crate::math::sin_cos(half);
        self.start + self.velocity.rotate(ch, sh) * (2.0 * r * sh)
    }
}

/// The quadratic's discriminant `a^2 - A c`, off the boundary (`c = |q|^2 - 1 > 0`),
/// as `1 - w^2` with `w = b - c/(2R)`: the same number (`a^2 + b^2 = |q|^2`), without
/// the cancellation of `a^2` against `c ~ |q|^2` that cost ~1e-16 |q|^2 absolute, and
/// put hit points of long flights inside their discs (3e-2 at n* = 1e-7).
#[inline(always)]
fn discriminant(b: f64, kappa: f64, c: f64) -> f64 {
    let w = b - 0.5 * kappa * c;
    (1.0 - w) * (1.0 + w)
}

/// Where a counter-clockwise slide on the unit disc at `O` meets the unit disc at
/// `O' = O + offset` (requires `0 < |offset| < 2`): returns the corner as a unit
/// vector from `O` (the polar direction at which the slide enters `O'`) and the same
/// point as a unit vector from `O'` (where the slide continues on `O'`).
#[inline]
pub fn corner(offset: Vec2, distance: f64) -> (Vec2, Vec2) {
    let u = offset * (1.0 / distance);
    let cos_g = 0.5 * distance;
    let sin_g = (1.0 - cos_g * cos_g).max(0.0).sqrt();
    let on_first = u.rotate(cos_g, -sin_g);
    let on_second = (-u).rotate(cos_g, sin_g);
    (on_first, on_second)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{TAU, ccw_angle};

    /// A tiny deterministic generator for test inputs (SplitMix64).
    struct TestRng(u64);
    impl TestRng {
        fn next_f64(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
        }
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next_f64()
        }
    }

    /// Brute force: march along the orbit in small steps, bisect the first step
    /// that ends inside the disc. Returns the arc length of first entry.
    fn brute_first_entry(o: &Orbit, centre: Vec2, s_max: f64, departed: bool) -> Option<f64> {
        let inside = |s: f64| (o.position(s) - centre).norm2() < 1.0;
        let steps = 200_000;
        let ds = s_max / steps as f64;
        // A departed orbit starts on the boundary moving out: skip the first tiny bit.
        let mut prev_inside = if departed { false } else { inside(0.0) };
        if prev_inside {
            return Some(0.0);
        }
        for k in 1..=steps {
            let s = k as f64 * ds;
            let now = inside(s);
            if now && !prev_inside {
                let (mut lo, mut hi) = (s - ds, s);
                for _ in 0..80 {
                    let mid = 0.5 * (lo + hi);
                    if inside(mid) { hi = mid } else { lo = mid }
                }
                return Some(hi);
            }
            prev_inside = now;
        }
        None
    }

    #[test]
    fn first_contact_agrees_with_brute_force_over_random_orbits_and_radii() {
        let mut rng = TestRng(42);
        let mut checked = 0;
        for case in 0..3000 {
            let r = match case % 5 {
                0 => rng.range(0.01, 0.2),
                1 => rng.range(0.2, 3.0),
                2 => rng.range(3.0, 50.0),
                3 => rng.range(50.0, 1e4),
                _ => f64::INFINITY,
            };
            let kappa = if r.is_finite() { 1.0 / r } else { 0.0 };
            let v = Vec2::from_angle(rng.range(0.0, TAU));
            let start = Vec2::new(0.0, 0.0);
            let orbit = Orbit::new(start, v, kappa);
            // Obstacles placed near the orbit so most cases hit.
            let s_max = if r.is_finite() { (TAU * r).min(60.0) } else { 20.0 };
            let along = rng.range(0.0, s_max);
            let off = rng.range(-1.6, 1.6);
            let p = orbit.position(along);
            let dir = if r.is_finite() { (p - orbit.centre()).normalized() } else { v.perp() };
            let centre = p + dir * off;
            if (centre - start).norm2() <= 1.0 + 1e-6 {
                continue;
            }
            let key = orbit.contact_key(centre, Approach::Fresh);
            let full = if r.is_finite() { TAU * r } else { 1e9 };
            let got = key.map(|k| orbit.arc_length_at_key(k)).filter(|&s| s <= s_max);
            let want = brute_first_entry(&orbit, centre, s_max, false);
            match (got, want) {
                (Some(g), Some(w)) => {
                    let tol = 1e-6 * s_max.max(1.0);
                    assert!((g - w).abs() < tol, "case {case}: R={r} got {g} want {w}");
                    let (pos, _) = orbit.state_at_key(key.unwrap_or(0.0));
                    let dist = (pos - centre).norm();
                    assert!((dist - 1.0).abs() < 1e-9, "case {case}: contact at distance {dist}");
                    checked += 1;
                }
                (None, None) => {}
                // Grazing misses/hits within the brute force's resolution are allowed.
                (g, w) => {
                    let depth = (0..2000)
                        .map(|k| (orbit.position(s_max * k as f64 / 2000.0) - centre).norm())
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        (depth - 1.0).abs() < 1e-6,
                        "case {case} R={r}: {g:?} vs {w:?} (closest {depth}, full {full})"
                    );
                }
            }
        }
        assert!(checked > 1000, "only {checked} hits were checked");
    }

    #[test]
    fn contact_key_equals_its_case_analysis() {
        let mut rng = TestRng(7);
        let axes = [Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0), Vec2::new(-1.0, 0.0), Vec2::new(0.0, -1.0)];
        let (mut seen_none, mut seen_boundary) = (0, 0);
        for case in 0..400_000 {
            let kappa = match case % 4 {
                0 => 0.0,
                1 => rng.range(0.0, 0.2),
                2 => rng.range(0.2, 5.0),
                _ => rng.range(5.0, 100.0),
            };
            // Axis-aligned velocities and offsets make the exact cases happen: the
            // start on the boundary (c = 0), tangents (a = 0), heading straight in.
            let velocity = if case % 3 == 0 { axes[case % 4] } else { Vec2::from_angle(rng.range(0.0, TAU)) };
            // A start on a 1/1024 grid, so that start + offset - start is the offset.
            let grid = |v: f64| (v * 1024.0).round() / 1024.0;
            let start = Vec2::new(grid(rng.range(-5.0, 5.0)), grid(rng.range(-5.0, 5.0)));
            let orbit = Orbit::new(start, velocity, kappa);
            let offset = match case % 5 {
                0 => axes[(case / 5) % 4],
                1 => axes[(case / 5) % 4] * rng.range(0.0, 1.0),
                _ => Vec2::from_angle(rng.range(0.0, TAU)) * rng.range(0.0, 2.5 / kappa.max(0.2) + 1.5),
            };
            let centre = orbit.start + offset;
            seen_boundary += usize::from((centre - orbit.start).norm2() == 1.0);
            for approach in [Approach::Fresh, Approach::Departed] {
                let want = orbit.contact_key_by_cases(centre, approach);
                let got = orbit.contact_key(centre, approach);
                seen_none += usize::from(want.is_none());
                assert_eq!(got.map(f64::to_bits), want.map(f64::to_bits), "{orbit:?} {centre:?} {approach:?}");
            }
        }
        assert!(seen_none > 10_000, "the cases without contact were hardly exercised ({seen_none})");
        assert!(seen_boundary > 10_000, "the start on a boundary was hardly exercised ({seen_boundary})");
    }

    #[test]
    fn departed_disc_is_reentered_only_by_circles() {
        let mut rng = TestRng(7);
        for case in 0..2000 {
            let r = if case % 3 == 0 { f64::INFINITY } else { rng.range(0.05, 20.0) };
            let kappa = if r.is_finite() { 1.0 / r } else { 0.0 };
            let centre = Vec2::new(0.3, -0.2);
            let normal = Vec2::from_angle(rng.range(0.0, TAU));
            let start = centre + normal;
            // Leave at an angle within (-pi/2, pi/2) of the outward normal.
            let v = normal.rotate_by(rng.range(-1.5, 1.5));
            let orbit = Orbit::new(start, v, kappa);
            let key = orbit.contact_key(centre, Approach::Departed);
            if r.is_finite() {
                let s = orbit.arc_length_at_key(key.expect("a circle through a disc re-enters it"));
                assert!(s > 0.0 && s < TAU * r + 1e-12);
                let want = brute_first_entry(&orbit, centre, TAU * r, true).expect("brute force finds re-entry");
                assert!((s - want).abs() < 1e-6 * (TAU * r).max(1.0), "case {case}: {s} vs {want}");
            } else {
                assert!(key.is_none());
            }
        }
    }

    #[test]
    fn tangencies_and_grazing_incidence() {
        // A line tangent to the disc (closest approach exactly 1) does not enter it.
        let orbit = Orbit::new(Vec2::new(-5.0, 0.0), Vec2::new(1.0, 0.0), 0.0);
        assert_eq!(orbit.contact_key(Vec2::new(0.0, 1.0), Approach::Fresh), Some(-1.0 / 5.0));
        assert!(orbit.contact_key(Vec2::new(0.0, 1.0 + 1e-12), Approach::Fresh).is_none());
        let key = orbit.contact_key(Vec2::new(0.0, 1.0 - 1e-12), Approach::Fresh).expect("grazing hit");
        let s = orbit.arc_length_at_key(key);
        // Entry at x = -sqrt(1 - (1-1e-12)^2) ~ -1.414e-6. Grazing entry is ill-conditioned:
        // an ulp of |q|^2 = 26 shifts s by ulp/(2 sqrt(D)) ~ 4e-9, but the point stays on the circle.
        assert!((s - (5.0 - (2e-12f64 - 1e-24).sqrt())).abs() < 1e-8, "{s}");
        let (p, _) = orbit.state_at_key(key);
        assert!(((p - Vec2::new(0.0, 1.0 - 1e-12)).norm() - 1.0).abs() < 1e-14);
        // A circle internally tangent to a disc from outside: R = 1 orbit around (0,1),
        // disc at (0, 3) touches it at (0, 2).
        let circ = Orbit::new(Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0), 1.0);
        let k = circ.contact_key(Vec2::new(0.0, 3.0), Approach::Fresh);
        if let Some(k) = k {
            let s = circ.arc_length_at_key(k);
            assert!((s - crate::math::PI).abs() < 1e-6);
        }
        assert!(circ.contact_key(Vec2::new(0.0, 3.0 + 1e-9), Approach::Fresh).is_none());
        // A disc enclosing the whole orbit's start region from inside the circle: the
        // orbit of radius 0.1 far from a disc never meets it.
        let tiny = Orbit::new(Vec2::new(0.0, 0.0), Vec2::new(0.0, 1.0), 10.0);
        assert!(tiny.contact_key(Vec2::new(2.0, 0.0), Approach::Fresh).is_none());
    }

    #[test]
    fn starting_on_a_boundary_pointing_inward_is_an_immediate_contact() {
        let orbit = Orbit::new(Vec2::new(1.0, 0.0), Vec2::new(-1.0, 0.0), 0.5);
        assert_eq!(orbit.contact_key(Vec2::new(0.0, 0.0), Approach::Fresh), Some(f64::NEG_INFINITY));
        assert_eq!(orbit.arc_length_at_key(f64::NEG_INFINITY), 0.0);
        // Roundoff: a start a hair inside counts as on the boundary.
        let inside = Orbit::new(Vec2::new(1.0 - 1e-15, 0.0), Vec2::new(-1.0, 0.0), 0.0);
        assert_eq!(inside.contact_key(Vec2::new(0.0, 0.0), Approach::Fresh), Some(f64::NEG_INFINITY));
    }

    #[test]
    fn corners_lie_on_both_circles_and_are_where_a_ccw_slide_enters() {
        let mut rng = TestRng(99);
        for _ in 0..10_000 {
            let d = rng.range(1e-6, 2.0 - 1e-9);
            let dir = Vec2::from_angle(rng.range(0.0, TAU));
            let o1 = Vec2::new(rng.range(-5.0, 5.0), rng.range(-5.0, 5.0));
            let o2 = o1 + dir * d;
            let (e1, e2) = corner(o2 - o1, (o2 - o1).norm());
            let p1 = o1 + e1;
            let p2 = o2 + e2;
            assert!((p1 - p2).norm() < 1e-12);
            assert!(((p1 - o2).norm() - 1.0).abs() < 1e-12);
            // Just after the corner (CCW on o1) the point is inside o2; just before, outside.
            let after = o1 + e1.rotate_by(1e-5);
            let before = o1 + e1.rotate_by(-1e-5);
            if d < 2.0 - 1e-6 {
                assert!((after - o2).norm() < 1.0);
                assert!((before - o2).norm() > 1.0);
            }
            // Continuing CCW on o2 from the corner leaves o1.
            let next = o2 + e2.rotate_by(1e-5);
            if d < 2.0 - 1e-6 {
                assert!((next - o1).norm() > 1.0);
            }
            let _ = ccw_angle(e1, e2);
        }
    }

    #[test]
    fn positions_stay_on_the_orbit_for_huge_and_tiny_radii() {
        for &r in &[1e-3, 0.5, 1.0, 2.0, 1e6] {
            let o = Orbit::new(Vec2::new(3.0, -1.0), Vec2::from_angle(0.3), 1.0 / r);
            for &s in &[0.0, 1e-9, 0.3, 17.0, 1e5, 1e10] {
                let p = o.position(s);
                let dist = (p - o.centre()).norm();
                assert!((dist - r).abs() <= 1e-9 * r.max(1.0) + 1e-12, "R={r} s={s} dist={dist}");
            }
        }
    }
}
