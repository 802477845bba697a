//! Small numeric building blocks shared by the whole simulator: 2-vectors, a
//! double-double time type, a monotone pseudo-angle, and the transcendental
//! functions.
//!
//! Every transcendental call goes through this module and through `libm` (a pure
//! Rust port of musl's libm) rather than the platform's C library, so a trajectory
//! is the same bit pattern on every machine, not just on this one.

use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::ops::{Add, Mul, Neg, Sub};

pub use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// `sin(x)` and `cos(x)` via libm (bit-reproducible across platforms).
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

/// `atan2(y, x)` in `[-pi, pi]`: libm's `atan` on the octant-reduced ratio (the
/// reduction libm's own `atan2` does, without its special-case dispatch); zeros,
/// infinities and NaN go to libm's `atan2`.
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    const PI_LO: f64 = 1.224_646_799_147_353_2e-16;
    let (ax, ay) = (x.abs(), y.abs());
    if !(ax < f64::INFINITY && ay < f64::INFINITY) || (ax == 0.0 && ay == 0.0) {
        return libm::atan2(y, x);
    }
    // The octant of a random direction is unpredictable, so one `atan` of the
    // reduced ratio and then choices between ready values, each on a floating-point
    // comparison (which x86 turns into a mask, not a branch): the same bits as
    // branching into two `atan` calls.
    let a = atan_unit(ay.min(ax) / ay.max(ax));
    let near_x = if x < 0.0 { PI - (a - PI_LO) } else { a };
    let near_y = if x < 0.0 { FRAC_PI_2 + a } else { FRAC_PI_2 - a };
    let a = if ay > ax { near_y } else { near_x };
    // `a >= 0` here; the result takes y's sign, a zero's sign included.
    a.copysign(y)
}

/// `atan(x)` for `x` in `[0, 1]`: libm's `atan` (FreeBSD's `s_atan.c`) to the bit,
/// without its branches. On `[0, 1]` libm picks one of three reductions by the
/// size of `x`: `x` itself below 7/16, `(2x - 1)/(2 + x)` below 11/16, else
/// `(x - 1)/(x + 1)`, then adds `atan(1/2)` or `atan(1)` in two parts. The three
/// are one formula `(p x - q)/(r + s x)` (multiplying by 1 and adding 0 are
/// exact), and the first case's `x - x S` equals the others' `hi - ((x S - lo) -
/// x)` with `hi = lo = 0` (IEEE subtraction is sign-symmetric), so a table lookup
/// replaces the branches, which the octants of random directions made
/// unpredictable. (libm returns `x` itself below 2^-27, which this formula also
/// gives, since `x S` is then below half an ulp of `x`.)
#[inline]
pub fn atan_unit(x: f64) -> f64 {
    // atan(1)'s high part is pi/4 rounded (0x3FE921FB_54442D18).
    const HI: [f64; 3] = [0.0, 4.636_476_090_008_061e-1, std::f64::consts::FRAC_PI_4];
    const LO: [f64; 3] = [0.0, 2.269_877_745_296_168_7e-17, 3.061_616_997_868_383e-17];
    const P: [f64; 3] = [1.0, 2.0, 1.0];
    const Q: [f64; 3] = [0.0, 1.0, 1.0];
    const R: [f64; 3] = [1.0, 2.0, 1.0];
    const S: [f64; 3] = [0.0, 1.0, 1.0];
    const AT: [f64; 11] = [
        3.333_333_333_333_293e-1,
        -1.999_999_999_987_648_3e-1,
        1.428_571_427_250_346_6e-1,
        -1.111_111_040_546_235_6e-1,
        9.090_887_133_436_507e-2,
        -7.691_876_205_044_83e-2,
        6.661_073_137_387_531e-2,
        -5.833_570_133_790_573_5e-2,
        4.976_877_994_615_932_4e-2,
        -3.653_157_274_421_691_6e-2,
        1.628_582_011_536_578_2e-2,
    ];
    let high_word = (x.to_bits() >> 32) as u32;
    let k = usize::from(high_word >= 0x3fdc_0000) + usize::from(high_word >= 0x3fe6_0000);
    let t = (P[k] * x - Q[k]) / (R[k] + S[k] * x);
    let z = t * t;
    let w = z * z;
    let s1 = z * (AT[0] + w * (AT[2] + w * (AT[4] + w * (AT[6] + w * (AT[8] + w * AT[10])))));
    let s2 = w * (AT[1] + w * (AT[3] + w * (AT[5] + w * (AT[7] + w * AT[9]))));
    HI[k] - (t * (s1 + s2) - LO[k] - t)
}

/// `exp(x)` via libm.
#[inline]
pub fn exp(x: f64) -> f64 {
    libm::exp(x)
}

/// `ln(x)` via libm.
#[inline]
pub fn ln(x: f64) -> f64 {
    libm::log(x)
}

/// `10^x` via libm.
#[inline]
pub fn pow10(x: f64) -> f64 {
    libm::pow(10.0, x)
}

/// `log10(x)` via libm.
#[inline]
pub fn log10(x: f64) -> f64 {
    libm::log10(x)
}

/// `x^y` via libm.
#[inline]
pub fn pow(x: f64, y: f64) -> f64 {
    libm::pow(x, y)
}

/// A point or direction in the plane.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

impl Vec2 {
    #[inline]
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    #[inline]
    pub fn dot(self, o: Vec2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// z component of the 3D cross product: positive when `o` is counter-clockwise of `self`.
    #[inline]
    pub fn cross(self, o: Vec2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    #[inline]
    pub fn norm2(self) -> f64 {
        self.dot(self)
    }
    #[inline]
    pub fn norm(self) -> f64 {
        self.norm2().sqrt()
    }
    /// The vector rotated by +90 degrees (the left normal of a direction).
    #[inline]
    pub fn perp(self) -> Vec2 {
        Vec2::new(-self.y, self.x)
    }
    /// Rotation by the angle whose cosine and sine are given.
    #[inline]
    pub fn rotate(self, cos: f64, sin: f64) -> Vec2 {
        Vec2::new(self.x * cos - self.y * sin, self.x * sin + self.y * cos)
    }
    /// Rotation by an angle in radians.
    #[inline]
    pub fn rotate_by(self, angle: f64) -> Vec2 {
        let (s, c) = sin_cos(angle);
        self.rotate(c, s)
    }
    /// The unit vector along `self`; directions are renormalised after every event
    /// so that rounding never accumulates in their length.
    #[inline]
    pub fn normalized(self) -> Vec2 {
        let n = self.norm();
        Vec2::new(self.x / n, self.y / n)
    }
    #[inline]
    pub fn from_angle(angle: f64) -> Vec2 {
        let (s, c) = sin_cos(angle);
        Vec2::new(c, s)
    }
    #[inline]
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    #[inline]
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}
impl Sub for Vec2 {
    type Output = Vec2;
    #[inline]
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}
impl Mul<f64> for Vec2 {
    type Output = Vec2;
    #[inline]
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}
impl Neg for Vec2 {
    type Output = Vec2;
    #[inline]
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

/// Pseudo-angle of a non-zero vector in `[0, 4)`: a cheap function that is strictly
/// increasing with the true polar angle in `[0, 2 pi)`, so angular order can be
/// decided without `atan2`.
#[inline]
pub fn pseudo_angle(v: Vec2) -> f64 {
    // Quadrant k in 0..4 counter-clockwise from +x; within it `k + t`, `t` in [0, 1)
    // the share of the next axis' component: y/(x+y), 1 - x/(y-x), 2 - y/(-x-y),
    // 3 + x/(x-y). Written as selects of one quotient (the same bits as those four
    // formulas), because the quadrant of a random direction is unpredictable and a
    // mispredicted branch costs more than the whole computation.
    let (x, y) = (v.x, v.y);
    let upper = y >= 0.0;
    let left = x < 0.0;
    // `s * |y| + (1 - s) * |x|` with `s` 0 or 1 is exact for finite components and
    // compiles without a branch (a select on `upper != left` would not).
    let s = f64::from(u8::from(upper != left));
    let numerator = s * y.abs() + (1.0 - s) * x.abs();
    let quadrant = 2 * u32::from(!upper) + u32::from(upper == left);
    quadrant as f64 + numerator / (x.abs() + y.abs())
}

/// The counter-clockwise angle in `[0, 2 pi)` from unit vector `from` to unit vector `to`.
#[inline]
pub fn ccw_angle(from: Vec2, to: Vec2) -> f64 {
    let a = atan2(from.cross(to), from.dot(to));
    a + if a < 0.0 { TAU } else { 0.0 }
}

/// A time as an unevaluated sum `hi + lo` of two doubles (double-double).
///
/// At t ~ 1e10 an f64 resolves only ~2e-6, which would ruin the MSD at the shortest
/// lags (0.01) of a long run; the pair keeps ~1e-22 relative precision, so segment
/// and sample times never drift however long the run.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Time {
    pub hi: f64,
    pub lo: f64,
}

#[inline]
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    let e = (a - (s - bb)) + (b - bb);
    (s, e)
}

#[inline]
fn quick_two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    (s, b - (s - a))
}

impl Time {
    pub const ZERO: Time = Time { hi: 0.0, lo: 0.0 };

    #[inline]
    pub fn from_f64(x: f64) -> Time {
        Time { hi: x, lo: 0.0 }
    }

    /// The exact product `a * b` (error-free via fused multiply-add).
    #[inline]
    pub fn product(a: f64, b: f64) -> Time {
        let p = a * b;
        let e = a.mul_add(b, -p);
        Time { hi: p, lo: e }
    }

    #[inline]
    pub fn add_f64(self, b: f64) -> Time {
        let (s, e) = two_sum(self.hi, b);
        let (hi, lo) = quick_two_sum(s, e + self.lo);
        Time { hi, lo }
    }

    #[inline]
    pub fn plus(self, b: Time) -> Time {
        let (s, e) = two_sum(self.hi, b.hi);
        let (t, f) = two_sum(self.lo, b.lo);
        let (s, e) = quick_two_sum(s, e + t);
        let (hi, lo) = quick_two_sum(s, e + f);
        Time { hi, lo }
    }

    /// `self - b` rounded to the nearest f64: exact enough for a duration.
    #[inline]
    pub fn minus(self, b: Time) -> f64 {
        let (s, e) = two_sum(self.hi, -b.hi);
        s + (e + (self.lo - b.lo))
    }

    /// `self - b` as the time a unit-speed circle of curvature `curvature` has run
    /// past its last full turn, rounded to the nearest f64 (the same bits as
    /// [`Time::minus`] within the first turn). An eternal orbit is sampled at any
    /// time: at t ~ 1e10 an f64 elapsed time resolves ~2e-6, which would put the
    /// phase, and so the displacement at a lag of 0.01, off by ~1e-4 relative; reduced
    /// here in double-double arithmetic with 2 pi to ~1e-32, the phase keeps ~1e-16 of
    /// a turn up to ~1e16 turns, and ~1e-12 at the most a run allows (T = 1e15 at
    /// R = 1e-6, ~1e20 turns).
    #[inline]
    pub fn minus_turns(self, b: Time, curvature: f64) -> f64 {
        /// 2 pi - TAU, to f64 precision.
        const TAU_LO: f64 = 2.449_293_598_294_706_4e-16;
        let c = curvature.abs();
        let (s, e) = two_sum(self.hi, -b.hi);
        if s * c <= TAU {
            return self.minus(b);
        }
        let (hi, lo) = quick_two_sum(s, e + (self.lo - b.lo));
        // One turn, 2 pi / c, as a pair: the residual of the division is exact (fma).
        let turn_hi = TAU / c;
        let turn_lo = ((-turn_hi).mul_add(c, TAU) + TAU_LO) / c;
        let turns = (hi / turn_hi).floor();
        let whole = Time::product(turns, turn_hi);
        let (d, f) = two_sum(hi, -whole.hi);
        d + (f + (lo - whole.lo - turns * turn_lo))
    }

    #[inline]
    pub fn to_f64(self) -> f64 {
        self.hi + self.lo
    }

    #[inline]
    pub fn total_cmp(&self, o: &Time) -> Ordering {
        match self.hi.total_cmp(&o.hi) {
            Ordering::Equal => self.lo.total_cmp(&o.lo),
            ord => ord,
        }
    }
    /// `self < o` (times are never NaN; a signed zero in `lo` is just zero).
    #[inline]
    pub fn lt(self, o: Time) -> bool {
        self.hi < o.hi || (self.hi == o.hi && self.lo < o.lo)
    }
    /// `self <= o`.
    #[inline]
    pub fn le(self, o: Time) -> bool {
        self.hi < o.hi || (self.hi == o.hi && self.lo <= o.lo)
    }
    #[inline]
    pub fn min(self, o: Time) -> Time {
        if self.le(o) { self } else { o }
    }
    #[inline]
    pub fn max(self, o: Time) -> Time {
        if o.le(self) { self } else { o }
    }
}

/// A sum with Neumaier compensation: adding 10^9 terms loses no more than a few ulps.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct CompensatedSum {
    pub sum: f64,
    pub compensation: f64,
}

impl CompensatedSum {
    #[inline]
    pub fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.compensation += (self.sum - t) + x;
        } else {
            self.compensation += (x - t) + self.sum;
        }
        self.sum = t;
    }
    #[inline]
    pub fn merge(&mut self, o: &CompensatedSum) {
        self.add(o.sum);
        self.compensation += o.compensation;
    }
    #[inline]
    pub fn value(&self) -> f64 {
        self.sum + self.compensation
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Test inputs uniform in [-1, 1) from a xorshift generator.
    fn uniform_in_minus_one_one(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    #[test]
    fn pseudo_angle_is_monotone_in_the_true_angle() {
        let mut prev = -1.0;
        for k in 0..100_000 {
            let a = TAU * (k as f64) / 100_000.0;
            let p = pseudo_angle(Vec2::from_angle(a));
            assert!(p > prev, "not increasing at angle {a}: {p} <= {prev}");
            assert!((0.0..4.0).contains(&p));
            prev = p;
        }
    }

    #[test]
    fn pseudo_angle_equals_its_four_quadrant_formulas() {
        let by_quadrant = |x: f64, y: f64| {
            if y >= 0.0 {
                if x >= 0.0 { y / (x + y) } else { 1.0 - x / (-x + y) }
            } else if x < 0.0 {
                2.0 - y / (-x - y)
            } else {
                3.0 + x / (x - y)
            }
        };
        let mut next = uniform_in_minus_one_one(0x1234_5678_9abc_def0);
        let axes = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0), (1.0, -0.0), (-1.0, -0.0), (1e-300, -1.0)];
        for (x, y) in axes.into_iter().chain((0..200_000).map(|_| (next(), next()))) {
            let v = Vec2::new(x, y);
            // Equal as numbers (a signed zero may differ, which no comparison sees).
            assert_eq!(pseudo_angle(v), by_quadrant(x, y), "at ({x}, {y})");
        }
    }

    #[test]
    fn atan2_agrees_with_libm() {
        let mut worst = 0.0f64;
        for i in 0..200_000 {
            let a = -PI + TAU * (i as f64 + 0.5) / 200_000.0;
            for r in [1e-300, 1e-8, 1.0, 3e7, 1e300] {
                let (s, c) = sin_cos(a);
                let (y, x) = (r * s, r * c);
                let (ours, theirs) = (atan2(y, x), libm::atan2(y, x));
                worst = worst.max((ours - theirs).abs() / theirs.abs().max(1e-300));
            }
        }
        assert!(worst <= 4.0 * f64::EPSILON, "worst relative difference {worst}");
        for (y, x) in [(0.0, 1.0), (-0.0, 1.0), (0.0, -1.0), (-0.0, -1.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 0.0)] {
            assert_eq!(atan2(y, x).to_bits(), libm::atan2(y, x).to_bits(), "({y}, {x})");
        }
    }

    #[test]
    fn atan2_equals_its_octant_formulas() {
        // The branching form `atan2` replaced: the same bits everywhere.
        let by_octant = |y: f64, x: f64| {
            const PI_LO: f64 = 1.224_646_799_147_353_2e-16;
            let (ax, ay) = (x.abs(), y.abs());
            if !(ax < f64::INFINITY && ay < f64::INFINITY) || (ax == 0.0 && ay == 0.0) {
                return libm::atan2(y, x);
            }
            let a = if ay <= ax {
                let a = libm::atan(ay / ax);
                if x < 0.0 { PI - (a - PI_LO) } else { a }
            } else {
                let a = libm::atan(ax / ay);
                if x < 0.0 { FRAC_PI_2 + a } else { FRAC_PI_2 - a }
            };
            if y < 0.0 || (y == 0.0 && y.is_sign_negative()) { -a } else { a }
        };
        let mut next = uniform_in_minus_one_one(0x0fed_cba9_8765_4321);
        let special = [0.0, -0.0, 1.0, -1.0, 1e-300, -1e-300, 3e300, -3e300, f64::INFINITY, f64::NEG_INFINITY];
        let pairs = special.iter().flat_map(|&y| special.iter().map(move |&x| (y, x)));
        let random = (0..300_000).map(|i| {
            let (y, x) = (next(), next());
            // Every fourth pair has equal magnitudes: the octant boundary.
            if i % 4 == 0 { (y, x.signum() * y.abs()) } else { (y * 10f64.powi(i % 7 - 3), x) }
        });
        for (y, x) in pairs.chain(random) {
            assert_eq!(atan2(y, x).to_bits(), by_octant(y, x).to_bits(), "atan2({y}, {x})");
        }
    }

    #[test]
    fn atan_unit_equals_libm_atan_on_zero_one() {
        // Random points of [0, 1], uniform and log-uniform, the reduction
        // boundaries 7/16 and 11/16 with their neighbours, and the tiny and
        // subnormal range where libm returns x itself.
        let mut next = uniform_in_minus_one_one(0x005e_ed0f_a7a1);
        let mut xs: Vec<f64> = vec![0.0, 1.0, f64::MIN_POSITIVE, 5e-324, 2f64.powi(-27), 0.4375, 0.6875, 0.5];
        for b in [0x3fdc_0000_0000_0000u64, 0x3fe6_0000_0000_0000, 0x3e40_0000_0000_0000, 0x3ff0_0000_0000_0000] {
            for d in 0..64 {
                xs.push(f64::from_bits(b - d));
                xs.push(f64::from_bits(b + d));
            }
        }
        for i in 0..1_000_000 {
            let u = 0.5 * (next() + 1.0);
            xs.push(if i % 2 == 0 { u } else { 10f64.powf(-30.0 * u) });
        }
        for x in xs.into_iter().filter(|x| (0.0..=1.0).contains(x)) {
            assert_eq!(atan_unit(x).to_bits(), libm::atan(x).to_bits(), "atan({x:e})");
        }
    }

    #[test]
    fn ccw_angle_range() {
        let e = Vec2::new(1.0, 0.0);
        assert_eq!(ccw_angle(e, e), 0.0);
        assert!((ccw_angle(e, Vec2::from_angle(-1e-3)) - (TAU - 1e-3)).abs() < 1e-12);
        assert!((ccw_angle(e, Vec2::new(0.0, 1.0)) - PI / 2.0).abs() < 1e-15);
    }

    #[test]
    fn double_double_keeps_short_differences_at_long_times() {
        // 1e10 + 0.01 k for k up to 1e6: f64 alone would be off by ~1e-6.
        let base = Time::from_f64(1e10);
        for k in [1u64, 7, 1000, 999_999] {
            let t = base.plus(Time::product(k as f64, 0.01));
            let d = t.minus(base);
            let want = k as f64 * 0.01;
            assert!((d - want).abs() <= want * 4e-16, "{d} vs {want}");
        }
        let a = Time::from_f64(5.0).add_f64(1e-20);
        assert!(Time::from_f64(5.0).lt(a));
        assert_eq!(a.minus(Time::from_f64(5.0)), 1e-20);
    }

    #[test]
    fn minus_turns_is_minus_within_a_turn_and_whole_turns_shorter_past_it() {
        let mut u = uniform_in_minus_one_one(0x5eed_0bb1);
        for _ in 0..100_000 {
            let curvature = pow10(6.0 * u()); // R from 1e-6 to 1e6
            let turn = TAU / curvature;
            let b = Time::from_f64(1e10 * (1.0 + u())).add_f64(1e-7 * u());
            // Within the first turn: the same bits as `minus`.
            let short = b.add_f64(0.5 * turn * (1.0 + u()) * 0.999);
            assert_eq!(short.minus_turns(b, curvature).to_bits(), short.minus(b).to_bits());
        }
        // Past it: the same phase, to ~1e-15 of a turn, where `minus` alone rounds the
        // elapsed time to an f64 (an elapsed time of 1e14 resolves only ~0.016). The
        // reference needs no 2 pi: for a curvature that is a power of two, `curvature`
        // times each half of the elapsed pair is exact, the sine's and cosine's own
        // argument reduction is exact, and the small low part is added by rotation.
        for _ in 0..100_000 {
            let curvature = pow10(6.0 * u()).log2().round().exp2();
            let hi = (1e14 * (1.0 + u())).max(TAU / curvature * 1.01);
            let lo = 0.49 * u() * (hi.next_up() - hi);
            let elapsed = Time { hi, lo };
            let reduced = elapsed.minus_turns(Time::ZERO, curvature);
            let (a, small) = (curvature * hi, curvature * lo);
            let want = Vec2::new(a.cos(), a.sin()).rotate_by(small);
            let got = Vec2::from_angle(curvature * reduced);
            let phase_error = (want - got).norm() / TAU;
            // A turn is known to ~2^-106 of itself (2 pi as a pair, and the rounding of
            // its low part's division): that error grows with the turns taken away.
            let turns = hi / (TAU / curvature);
            let bound = 1e-15 + 8.0 * 2f64.powi(-106) * turns;
            assert!(
                phase_error < bound,
                "curvature {curvature}, elapsed {hi:e} + {lo:e}: phase off by {phase_error:e} of a turn (bound {bound:e})"
            );
        }
    }

    #[test]
    fn compensated_sum_is_accurate() {
        let mut s = CompensatedSum::default();
        s.add(1e16);
        for _ in 0..1000 {
            s.add(1.0);
        }
        s.add(-1e16);
        assert_eq!(s.value(), 1000.0);
    }
}
