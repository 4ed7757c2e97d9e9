//! The floating-point types the Sinkhorn kernels run on (`f32` and `f64`) and their
//! vectorizable slice kernels: `exp`, dot product and `axpy`.
//!
//! The slice kernels are plain Rust loops over fixed-width lane arrays so that LLVM
//! vectorizes them; [`dispatch`] runs a closure under the widest instruction set the
//! processor offers (AVX2 + FMA on x86-64), so the same loops compile to wide code
//! without `unsafe` or a `target-cpu` flag.

use core::fmt::Debug;
use core::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

use faer::traits::pulp;

/// Defines a kernel function twice: the baseline build, and a copy compiled with AVX2 and
/// FMA that the function calls instead when the processor has them (detected at run time,
/// cached by `std`). The body is an `#[inline(always)]` function inlined into a
/// `#[target_feature]` one, so the features reach it for certain; a closure handed to
/// [`dispatch`] is left to the inliner's judgement, and when it is not inlined it runs at
/// the baseline's SSE2 width (as `perf annotate` showed for the exp-domain iteration).
///
/// Exported for the other crates' host kernels (the network's key sums); the kernel's
/// generic parameter must be bound by [`SinkhornScalar`], which must be in scope.
#[macro_export]
macro_rules! simd_kernel {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident<$t:ident: SinkhornScalar>($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty
        $body:block
    ) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments, clippy::unused_unit)]
        // The one unsafe call of the crate: a `#[target_feature]` function called after
        // detecting its features.
        #[allow(unsafe_code)]
        $vis fn $name<$t: SinkhornScalar>($($arg: $ty),*) -> $ret {
            #[inline(always)]
            #[allow(clippy::too_many_arguments, clippy::unused_unit)]
            fn body<$t: SinkhornScalar>($($arg: $ty),*) -> $ret $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments, clippy::unused_unit)]
                fn avx2<$t: SinkhornScalar>($($arg: $ty),*) -> $ret {
                    body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: both features were detected on this processor.
                    return unsafe { avx2($($arg),*) };
                }
            }
            body($($arg),*)
        }
    };
}
pub(crate) use crate::simd_kernel;

/// Runs `f` with the processor's widest SIMD feature set enabled for everything that
/// inlines into it.
#[inline(always)]
pub(crate) fn dispatch<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// A real floating-point type the Sinkhorn kernels accept: implemented for `f32` and `f64`.
pub trait SinkhornScalar:
    Copy
    + Send
    + Sync
    + Debug
    + PartialOrd
    + Default
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + 'static
{
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// Negative infinity.
    const NEG_INFINITY: Self;
    /// Name of the type, for messages and benchmark labels.
    const NAME: &'static str;
    /// Scalings `u`, `v` of the exp-domain iteration are absorbed into the log duals once
    /// they leave `[1 / ABSORB, ABSORB]`.
    const ABSORB: Self;
    /// Row or column sums of the kernel below this are treated as underflowed.
    const TINY: Self;
    /// Relative tolerance for the agreement of the two marginal sums.
    const MASS_TOLERANCE: f64;

    /// Converts from `f64` (rounding for `f32`).
    fn from_f64(x: f64) -> Self;
    /// Converts to `f64` (exact).
    fn to_f64(self) -> f64;
    /// `e^self` (the standard library's).
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// Whether the value is neither NaN nor infinite.
    fn is_finite(self) -> bool;
    /// The larger of two values (the non-NaN one if one is NaN).
    fn max(self, other: Self) -> Self;
    /// The larger of two values that are each `+0`, positive or `+inf`, compared as the
    /// signed integers of their bits (which order such values as the floats). Unlike
    /// [`Self::max`] it has no NaN case, so an in-place running maximum compiles to a
    /// plain store instead of a masked one (slow on AMD Zen); a NaN wins over any number.
    fn max_non_negative(self, other: Self) -> Self;

    /// An integer that orders pairs `(x, index)` of a value `x >= +0` and an index: by
    /// value, then the smaller index first. A running maximum of keys is the first index
    /// of the largest value, and, an integer maximum, it vectorizes without masked stores.
    type OrderKey: Copy + Ord + Send + Sync + Debug;
    /// A key below every [`Self::order_key`].
    const LOWEST_KEY: Self::OrderKey;
    /// The key of `(self, index)`: the value's bits above the complement of the index.
    fn order_key(self, index: u32) -> Self::OrderKey;
    /// The value and index a key was made of; [`Self::LOWEST_KEY`] gives no index.
    fn from_order_key(key: Self::OrderKey) -> (Self, Option<u32>);
    /// Replaces every `x` in `xs` by `e^x`, vectorizably. Accurate to a few ulps on the
    /// normal range; results below the smallest normal number are flushed to zero.
    fn exp_in_place(xs: &mut [Self]);
}

/// Lane count of the unrolled slice loops: wide enough for AVX-512 in `f32`.
const LANES: usize = 16;

macro_rules! impl_scalar {
    ($t:ty, $int:ty, $key:ty, $name:literal, $absorb:expr, $tiny:expr, $mass_tol:expr, $shift:expr,
     $ln2hi:expr, $ln2lo:expr, $lo:expr, $hi:expr, $mant:expr, $bias:expr,
     [$($c:expr),+ $(,)?]) => {
        impl SinkhornScalar for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const NEG_INFINITY: Self = <$t>::NEG_INFINITY;
            const NAME: &'static str = $name;
            const ABSORB: Self = $absorb;
            const TINY: Self = $tiny;
            const MASS_TOLERANCE: f64 = $mass_tol;

            #[inline(always)]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline(always)]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn max(self, other: Self) -> Self {
                <$t>::max(self, other)
            }

            type OrderKey = $key;
            const LOWEST_KEY: $key = <$key>::MIN;

            #[inline(always)]
            fn order_key(self, index: u32) -> $key {
                // Non-negative values have the sign bit clear, so the key is >= 0.
                (((self.to_bits() as $key) << 32) | <$key>::from(u32::MAX - index))
            }

            fn from_order_key(key: $key) -> (Self, Option<u32>) {
                if key < 0 {
                    return (<$t>::NEG_INFINITY, None);
                }
                let index = u32::MAX - (key & <$key>::from(u32::MAX)) as u32;
                (<$t>::from_bits((key >> 32) as _), Some(index))
            }

            #[inline(always)]
            fn max_non_negative(self, other: Self) -> Self {
                let (a, b) = (self.to_bits() as $int, other.to_bits() as $int);
                <$t>::from_bits(a.max(b) as _)
            }

            #[inline(always)]
            fn exp_in_place(xs: &mut [Self]) {
                // Cody-Waite reduction x = k ln2 + r, |r| <= ln2 / 2, Taylor polynomial for
                // e^r, and 2^k assembled in the exponent bits. Rounding k with the
                // 1.5 * 2^mantissa shifter keeps every step branch-free, so it vectorizes.
                const LOG2E: $t = core::f64::consts::LOG2_E as $t;
                const LN2_HI: $t = $ln2hi;
                const LN2_LO: $t = $ln2lo;
                const SHIFT: $t = $shift;
                const COEFFS: &[$t] = &[$($c),+];
                #[inline(always)]
                fn one(x: $t) -> $t {
                    let xc = x.clamp($lo, $hi);
                    let t = xc * LOG2E + SHIFT;
                    let kf = t - SHIFT;
                    let r = (xc - kf * LN2_HI) - kf * LN2_LO;
                    let mut p = COEFFS[0];
                    let mut i = 1;
                    while i < COEFFS.len() {
                        p = p * r + COEFFS[i];
                        i += 1;
                    }
                    let k = t.to_bits().wrapping_sub(SHIFT.to_bits());
                    let scale = <$t>::from_bits(k.wrapping_add($bias) << $mant);
                    let y = p * scale;
                    let y = if x < $lo { 0.0 } else { y };
                    if x > $hi { <$t>::INFINITY } else { y }
                }
                let (chunks, rest) = xs.as_chunks_mut::<LANES>();
                for c in chunks {
                    for x in c.iter_mut() {
                        *x = one(*x);
                    }
                }
                for x in rest {
                    *x = one(*x);
                }
            }
        }
    };
}

impl_scalar!(
    f64,
    i64,
    i128,
    "f64",
    1e50,
    1e-290,
    1e-10,
    6_755_399_441_055_744.0,
    // ln 2 split so that k * LN2_HI is exact for |k| < 2^11.
    0.693_147_180_369_123_8,
    1.908_214_929_270_587_7e-10,
    -708.0,
    709.0,
    52,
    1023,
    [
        1.0 / 6_227_020_800.0,
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ]
);

impl_scalar!(
    f32,
    i32,
    i64,
    "f32",
    1e8,
    1e-30,
    1e-5,
    12_582_912.0,
    // 355 / 512 and its remainder: k * LN2_HI is exact for |k| < 2^15.
    355.0 / 512.0,
    -2.121_944_4e-4,
    -87.0,
    88.0,
    23,
    127,
    [
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0
    ]
);

/// `sum_k a_k b_k` with `LANES` independent accumulators.
#[inline(always)]
pub(crate) fn dot<T: SinkhornScalar>(a: &[T], b: &[T]) -> T {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let (ac, ar) = a.as_chunks::<LANES>();
    let (bc, br) = b.as_chunks::<LANES>();
    let mut acc = [T::ZERO; LANES];
    for (x, y) in ac.iter().zip(bc) {
        for l in 0..LANES {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = T::ZERO;
    for (x, y) in ar.iter().zip(br) {
        s += *x * *y;
    }
    for l in 0..LANES {
        s += acc[l];
    }
    s
}

/// `y += alpha x`.
#[inline(always)]
pub(crate) fn axpy<T: SinkhornScalar>(alpha: T, x: &[T], y: &mut [T]) {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &mut y[..n]);
    let (xc, xr) = x.as_chunks::<LANES>();
    let (yc, yr) = y.as_chunks_mut::<LANES>();
    for (xs, ys) in xc.iter().zip(yc) {
        for l in 0..LANES {
            ys[l] += alpha * xs[l];
        }
    }
    for (xs, ys) in xr.iter().zip(yr) {
        *ys += alpha * *xs;
    }
}

/// `y += x`, element-wise.
#[inline(always)]
pub(crate) fn add_assign<T: SinkhornScalar>(x: &[T], y: &mut [T]) {
    for (ys, xs) in y.iter_mut().zip(x) {
        *ys += *xs;
    }
}

/// Largest element (`-inf` for an empty slice).
#[inline(always)]
pub(crate) fn max_of<T: SinkhornScalar>(xs: &[T]) -> T {
    let (xc, xr) = xs.as_chunks::<LANES>();
    let mut acc = [T::NEG_INFINITY; LANES];
    for c in xc {
        for l in 0..LANES {
            acc[l] = if c[l] > acc[l] { c[l] } else { acc[l] };
        }
    }
    let mut m = T::NEG_INFINITY;
    for x in xr.iter().chain(acc.iter()) {
        m = if *x > m { *x } else { m };
    }
    m
}

/// Smallest element (`+inf` for an empty slice; NaN entries are skipped).
#[inline(always)]
pub(crate) fn min_of<T: SinkhornScalar>(xs: &[T]) -> T {
    let inf = -T::NEG_INFINITY;
    let (xc, xr) = xs.as_chunks::<LANES>();
    let mut acc = [inf; LANES];
    for c in xc {
        for l in 0..LANES {
            acc[l] = if c[l] < acc[l] { c[l] } else { acc[l] };
        }
    }
    let mut m = inf;
    for x in xr.iter().chain(acc.iter()) {
        m = if *x < m { *x } else { m };
    }
    m
}

/// Sum with `LANES` independent accumulators.
#[inline(always)]
pub(crate) fn sum_of<T: SinkhornScalar>(xs: &[T]) -> T {
    let (xc, xr) = xs.as_chunks::<LANES>();
    let mut acc = [T::ZERO; LANES];
    for c in xc {
        for l in 0..LANES {
            acc[l] += c[l];
        }
    }
    let mut s = T::ZERO;
    for x in xr.iter().chain(acc.iter()) {
        s += *x;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn exp_matches_std_f64() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut xs: Vec<f64> = (0..4099).map(|_| rng.random_range(-700.0..700.0)).collect();
        xs.extend([0.0, -0.0, 1.0, -1.0, 0.346, -0.347, 708.9, -707.9]);
        let mut ys = xs.clone();
        dispatch(|| f64::exp_in_place(&mut ys));
        for (x, y) in xs.iter().zip(&ys) {
            assert_relative_eq!(*y, x.exp(), max_relative = 4.0 * f64::EPSILON);
        }
    }

    #[test]
    fn exp_matches_std_f32() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut xs: Vec<f32> = (0..4099).map(|_| rng.random_range(-86.0..87.0)).collect();
        xs.extend([0.0, 1.0, -1.0, 0.346, -0.347]);
        let mut ys = xs.clone();
        f32::exp_in_place(&mut ys);
        for (x, y) in xs.iter().zip(&ys) {
            assert_relative_eq!(*y, x.exp(), max_relative = 4.0 * f32::EPSILON);
        }
    }

    #[test]
    fn exp_saturates_outside_the_normal_range() {
        let mut ys = [-1e4_f64, -709.0, f64::NEG_INFINITY, 710.0, f64::INFINITY];
        f64::exp_in_place(&mut ys);
        assert_eq!(ys, [0.0, 0.0, 0.0, f64::INFINITY, f64::INFINITY]);
        let mut zs = [-1e4_f32, -88.0, f32::NEG_INFINITY, 89.0];
        f32::exp_in_place(&mut zs);
        assert_eq!(zs, [0.0, 0.0, 0.0, f32::INFINITY]);
    }

    #[test]
    fn reductions_match_naive_loops() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let a: Vec<f64> = (0..37).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f64> = (0..37).map(|_| rng.random_range(-1.0..1.0)).collect();
        let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert_relative_eq!(dot(&a, &b), naive, epsilon = 1e-14);
        assert_relative_eq!(sum_of(&a), a.iter().sum::<f64>(), epsilon = 1e-14);
        let m = a.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(max_of(&a), m);
        let mut y = b.clone();
        axpy(2.0, &a, &mut y);
        for k in 0..37 {
            assert_relative_eq!(y[k], b[k] + 2.0 * a[k], epsilon = 1e-15);
        }
    }

    #[test]
    fn max_of_non_negative_values_equals_the_float_max() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let f32s = [
            0.0_f32,
            f32::MIN_POSITIVE,
            1e-42,
            0.5,
            1.0,
            3e38,
            f32::INFINITY,
        ];
        let f64s = [
            0.0_f64,
            f64::MIN_POSITIVE,
            5e-320,
            0.5,
            1.0,
            1e300,
            f64::INFINITY,
        ];
        for (&x, &y) in f32s.iter().zip(f32s.iter().rev()) {
            assert_eq!(x.max_non_negative(y), x.max(y));
        }
        for (&x, &y) in f64s.iter().zip(f64s.iter().rev()) {
            assert_eq!(x.max_non_negative(y), x.max(y));
        }
        for _ in 0..1000 {
            let (x, y) = (
                rng.random_range(0.0..1e3_f32),
                rng.random_range(0.0..1e3_f32),
            );
            assert_eq!(x.max_non_negative(y), x.max(y));
        }
        // `-0` orders below `+0`, as the signed bits say.
        assert_eq!(
            (-0.0_f32).max_non_negative(0.0).to_bits(),
            0.0_f32.to_bits()
        );
    }

    #[test]
    fn order_keys_order_by_value_then_the_smaller_index() {
        let pairs = [
            (0.0_f32, 7),
            (0.0, 3),
            (1e-42, 9),
            (0.5, 2),
            (0.5, 1),
            (2.0, 5),
        ];
        let keys: Vec<i64> = pairs.iter().map(|&(x, i)| x.order_key(i)).collect();
        // Each pair ranks above the one before it.
        for w in keys.windows(2) {
            assert!(w[1] > w[0]);
        }
        assert!(keys.iter().all(|&k| k > f32::LOWEST_KEY));
        for (&(x, i), &k) in pairs.iter().zip(&keys) {
            assert_eq!(f32::from_order_key(k), (x, Some(i)));
        }
        assert_eq!(f32::from_order_key(f32::LOWEST_KEY).1, None);
        let big = 1e300_f64.order_key(u32::MAX);
        assert!(big > 1e299_f64.order_key(0));
        assert_eq!(f64::from_order_key(big), (1e300, Some(u32::MAX)));
        assert_eq!(f64::from_order_key(f64::LOWEST_KEY).1, None);
    }
}
