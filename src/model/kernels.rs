//! The dense, sparse and elementwise kernels of the training engine
//! ([`super::engine`]), written once over a tiny vector abstraction
//! (`Simd`) and compiled for AVX2 with FMA, chosen at run time (with
//! AVX-512F's sixteen lanes for the sparse products' long rows where the
//! CPU has it), and portably (eight-lane arrays, a multiply and an add)
//! for other CPUs and for the tests that check they all agree.
//!
//! Why not `gemm`: the network's products are thin (inner dimensions 3 to
//! 192, 3 to 96 output columns) and there are thousands of them per epoch
//! on blocks of a few thousand rows that sit in L2; gemm's packing and
//! dispatch cost more there than the arithmetic. Here a product reads its
//! left operand in place, in whatever segmented layout the engine keeps it
//! (the `K` Chebyshev terms of a row are `K` separate blocks, see [`Seg`]),
//! so "one product with inner dimension `K * cin`" needs no interleaving
//! copy, and the bias and ELU are applied in registers before the one store.
//!
//! Register budget: AVX2 has 16 vector registers, so a tile holds at most
//! 12 accumulators plus the vectors loaded per step (`R * NV + NV + 1 <= 16`).
//!
//! Every public function checks the sizes of its slices and then works on
//! raw pointers inside those bounds.

use super::sparse::Csr;

/// Which instruction set the kernels use: detected once, or forced to the
/// portable code (tests, CPUs without AVX2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Isa(IsaKind);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum IsaKind {
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX2 kernels, and AVX-512 for the sparse products' wide rows.
    #[cfg(target_arch = "x86_64")]
    Avx512,
    Portable,
}

impl Isa {
    /// AVX2 with FMA where the CPU has them, else the portable kernels.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            if std::is_x86_feature_detected!("avx512f") {
                return Self(IsaKind::Avx512);
            }
            return Self(IsaKind::Avx2);
        }
        Self::portable()
    }

    /// These kernels without AVX-512 (the same as they are without it).
    pub fn without_avx512(self) -> Self {
        match self.0 {
            #[cfg(target_arch = "x86_64")]
            IsaKind::Avx512 => Self(IsaKind::Avx2),
            _ => self,
        }
    }

    /// Whether the sparse products use AVX-512.
    pub fn is_avx512(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        if self.0 == IsaKind::Avx512 {
            return true;
        }
        false
    }

    /// The portable kernels, whatever the CPU.
    pub fn portable() -> Self {
        Self(IsaKind::Portable)
    }

    /// Whether these are the AVX2 kernels.
    pub fn is_avx2(self) -> bool {
        self.0 != IsaKind::Portable
    }
}

/// `LANES` `f32` lanes (eight; sixteen for AVX-512) and the few operations
/// the kernels need. Every method is `unsafe`: pointers must be valid for
/// `LANES` values (or `n`), and an intrinsics implementation may only run
/// where the CPU has its features.
trait Simd {
    const LANES: usize;
    type V: Copy;
    unsafe fn zero() -> Self::V;
    unsafe fn splat(x: f32) -> Self::V;
    unsafe fn load(p: *const f32) -> Self::V;
    /// The first `n < LANES` values, zeros after.
    unsafe fn load_part(p: *const f32, n: usize) -> Self::V;
    unsafe fn store(p: *mut f32, v: Self::V);
    /// Stores the first `n < LANES` lanes.
    unsafe fn store_part(p: *mut f32, v: Self::V, n: usize);
    /// `a * b + c` (one rounding where the CPU fuses it).
    unsafe fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    unsafe fn mul(a: Self::V, b: Self::V) -> Self::V;
    unsafe fn sub(a: Self::V, b: Self::V) -> Self::V;
    /// The larger of `a` and `b`, and `b` where either is a NaN (x86's
    /// rule: so `max(-87, x)` keeps a NaN `x`).
    unsafe fn max(a: Self::V, b: Self::V) -> Self::V;
    /// Each lane's bits moved 23 places up, as a float: `2^n` from a sum
    /// with [`ELU_SHIFTER`] (see [`elu`]).
    unsafe fn shift_exponent(v: Self::V) -> Self::V;
    /// `if_negative` where `x`'s sign bit is set, `x` elsewhere.
    unsafe fn where_negative(x: Self::V, if_negative: Self::V) -> Self::V;
    /// The ELU's derivative from its output `h`, times `d`: `d` where
    /// `h > 0`, `d * (h + 1)` elsewhere.
    unsafe fn elu_grad(d: Self::V, h: Self::V) -> Self::V;

    /// ELU with alpha 1: [`elu`] on every lane, the same operations in the
    /// same order, so the same values bit for bit (fused as `elu::<true>`
    /// where `fma` is, else as `elu::<false>`; a NaN stays a NaN).
    #[inline(always)]
    unsafe fn elu(x: Self::V) -> Self::V {
        let shifter = Self::splat(ELU_SHIFTER);
        let z = Self::max(Self::splat(-87.0), x);
        let shifted = Self::fma(z, Self::splat(std::f32::consts::LOG2_E), shifter);
        let n = Self::sub(shifted, shifter);
        // `n * -ln2` rounds as `-n * ln2`: the sign is exact.
        let r = Self::fma(n, Self::splat(-std::f32::consts::LN_2), z);
        let q = Self::fma(Self::splat(1.0 / 5040.0), r, Self::splat(1.0 / 720.0));
        let q = Self::fma(q, r, Self::splat(1.0 / 120.0));
        let q = Self::fma(q, r, Self::splat(1.0 / 24.0));
        let q = Self::fma(q, r, Self::splat(1.0 / 6.0));
        let q = Self::fma(q, r, Self::splat(0.5));
        let em1 = Self::fma(Self::mul(r, r), q, r);
        let scale = Self::shift_exponent(shifted);
        let neg = Self::fma(scale, em1, Self::sub(scale, Self::splat(1.0)));
        Self::where_negative(x, neg)
    }
}

/// Fused multiply-add when `FMA` (the AVX2 kernels' rounding), else a
/// multiply and an add (`mul_add` without the instruction calls libm).
#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// The network's ELU (alpha 1): `x` for `x > 0`, `e^x - 1` otherwise, with
/// the rounding of the AVX2 kernels when `FMA` and of the portable ones
/// otherwise.
///
/// libm's `expm1f` is a call per negative activation, so `e^x - 1` is one
/// polynomial here: `e^x - 1 = 2^n (e^r - 1) + (2^n - 1)` with `r = x - n
/// ln 2` in `[-ln2/2, ln2/2]` and `e^r - 1 = r + r^2 q(r)`, which keeps full
/// relative accuracy near 0 (where `n = 0` and no 1 is added and taken
/// away). Relative error below 4e-7 over `[-88, 0]`, tested against
/// `exp_m1`.
///
/// Fifteen vector operations, as few as the accuracy allows, since it runs
/// on every activation of the layers that have one: `ln 2` is one constant, since
/// its rounding error, `n` times 2e-9 in `r`, is relative to `e^x`, and
/// where `n != 0` that is below half of `|e^x - 1|`; the rounding shifter
/// carries the exponent bias, so `2^n`'s bits are the shifted sum's low
/// bits moved into the exponent field (one shift); the clamp at -87 keeps
/// `n >= -126`; the sign decides between `x` and the polynomial, whose
/// value for `x > 0` is discarded unclamped.
#[inline(always)]
pub fn elu<const FMA: bool>(x: f32) -> f32 {
    // Not `f32::max`, which takes -87 for a NaN: a NaN stays one.
    let z = if x < -87.0 { -87.0 } else { x };
    let shifted = madd::<FMA>(z, std::f32::consts::LOG2_E, ELU_SHIFTER);
    let n = shifted - ELU_SHIFTER;
    let r = madd::<FMA>(-n, std::f32::consts::LN_2, z);
    // q(r) = 1/2 + r/6 + ... + r^5/7!; the first omitted term of e^r - 1,
    // r^8/8!, is below 2e-8 of the result for |r| < ln2/2.
    let q = 1.0 / 5040.0;
    let q = madd::<FMA>(q, r, 1.0 / 720.0);
    let q = madd::<FMA>(q, r, 1.0 / 120.0);
    let q = madd::<FMA>(q, r, 1.0 / 24.0);
    let q = madd::<FMA>(q, r, 1.0 / 6.0);
    let q = madd::<FMA>(q, r, 0.5);
    let em1 = madd::<FMA>(r * r, q, r);
    let scale = f32::from_bits(shifted.to_bits() << 23);
    let neg = madd::<FMA>(scale, em1, scale - 1.0);
    if x.is_sign_negative() {
        neg
    } else {
        x
    }
}

/// `1.5 * 2^23 + 127`: adding it rounds to an integer `n + 127`, which then
/// sits in the low mantissa bits (the bits above them shift out of a
/// 32-bit word when moved into the exponent field).
const ELU_SHIFTER: f32 = 12_583_039.0;

/// Plain arrays: LLVM vectorises them to the baseline's SSE2.
struct Portable;

impl Simd for Portable {
    const LANES: usize = 8;
    type V = [f32; 8];
    #[inline(always)]
    unsafe fn zero() -> Self::V {
        [0.0; 8]
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self::V {
        [x; 8]
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self::V {
        std::ptr::read_unaligned(p as *const [f32; 8])
    }
    #[inline(always)]
    unsafe fn load_part(p: *const f32, n: usize) -> Self::V {
        let mut v = [0.0; 8];
        std::ptr::copy_nonoverlapping(p, v.as_mut_ptr(), n);
        v
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: Self::V) {
        std::ptr::write_unaligned(p as *mut [f32; 8], v)
    }
    #[inline(always)]
    unsafe fn store_part(p: *mut f32, v: Self::V, n: usize) {
        std::ptr::copy_nonoverlapping(v.as_ptr(), p, n);
    }
    #[inline(always)]
    unsafe fn fma(a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        std::array::from_fn(|i| a[i] * b[i] + c[i])
    }
    #[inline(always)]
    unsafe fn mul(a: Self::V, b: Self::V) -> Self::V {
        std::array::from_fn(|i| a[i] * b[i])
    }
    #[inline(always)]
    unsafe fn sub(a: Self::V, b: Self::V) -> Self::V {
        std::array::from_fn(|i| a[i] - b[i])
    }
    #[inline(always)]
    unsafe fn max(a: Self::V, b: Self::V) -> Self::V {
        std::array::from_fn(|i| if b[i] < a[i] { a[i] } else { b[i] })
    }
    #[inline(always)]
    unsafe fn shift_exponent(v: Self::V) -> Self::V {
        v.map(|x| f32::from_bits(x.to_bits() << 23))
    }
    #[inline(always)]
    unsafe fn where_negative(x: Self::V, if_negative: Self::V) -> Self::V {
        std::array::from_fn(|i| if x[i].is_sign_negative() { if_negative[i] } else { x[i] })
    }
    #[inline(always)]
    unsafe fn elu_grad(d: Self::V, h: Self::V) -> Self::V {
        std::array::from_fn(|i| if h[i] > 0.0 { d[i] } else { d[i] * (h[i] + 1.0) })
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Simd;
    use std::arch::x86_64::*;

    /// AVX2 and FMA intrinsics. Only used inside functions compiled with
    /// `#[target_feature(enable = "avx2,fma")]`, which [`super::Isa`]
    /// selects after checking the CPU.
    pub(super) struct Avx2;

    #[inline(always)]
    unsafe fn mask(n: usize) -> __m256i {
        _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7))
    }

    impl Simd for Avx2 {
        const LANES: usize = 8;
        type V = __m256;
        #[inline(always)]
        unsafe fn zero() -> __m256 {
            _mm256_setzero_ps()
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> __m256 {
            _mm256_set1_ps(x)
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m256 {
            _mm256_loadu_ps(p)
        }
        #[inline(always)]
        unsafe fn load_part(p: *const f32, n: usize) -> __m256 {
            _mm256_maskload_ps(p, mask(n))
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m256) {
            _mm256_storeu_ps(p, v)
        }
        #[inline(always)]
        unsafe fn store_part(p: *mut f32, v: __m256, n: usize) {
            _mm256_maskstore_ps(p, mask(n), v)
        }
        #[inline(always)]
        unsafe fn fma(a: __m256, b: __m256, c: __m256) -> __m256 {
            _mm256_fmadd_ps(a, b, c)
        }
        #[inline(always)]
        unsafe fn mul(a: __m256, b: __m256) -> __m256 {
            _mm256_mul_ps(a, b)
        }
        #[inline(always)]
        unsafe fn sub(a: __m256, b: __m256) -> __m256 {
            _mm256_sub_ps(a, b)
        }
        #[inline(always)]
        unsafe fn max(a: __m256, b: __m256) -> __m256 {
            _mm256_max_ps(a, b)
        }
        #[inline(always)]
        unsafe fn shift_exponent(v: __m256) -> __m256 {
            _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_castps_si256(v)))
        }
        #[inline(always)]
        unsafe fn where_negative(x: __m256, if_negative: __m256) -> __m256 {
            // blendv picks by each lane's sign bit.
            _mm256_blendv_ps(x, if_negative, x)
        }
        #[inline(always)]
        unsafe fn elu_grad(d: __m256, h: __m256) -> __m256 {
            let damped = _mm256_mul_ps(d, _mm256_add_ps(h, _mm256_set1_ps(1.0)));
            _mm256_blendv_ps(damped, d, _mm256_cmp_ps::<_CMP_GT_OQ>(h, _mm256_setzero_ps()))
        }
    }
}

// The AVX-512 intrinsics are stable since Rust 1.89 (the crate's
// rust-version).
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Simd;
    use std::arch::x86_64::*;

    /// AVX-512F intrinsics, sixteen lanes. Only used inside functions
    /// compiled with `#[target_feature(enable = "avx2,fma,avx512f")]`, which
    /// [`super::Isa`] selects after checking the CPU.
    pub(super) struct Avx512;

    #[inline(always)]
    fn mask(n: usize) -> __mmask16 {
        ((1u32 << n) - 1) as __mmask16
    }

    impl Simd for Avx512 {
        const LANES: usize = 16;
        type V = __m512;
        #[inline(always)]
        unsafe fn zero() -> __m512 {
            _mm512_setzero_ps()
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> __m512 {
            _mm512_set1_ps(x)
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m512 {
            _mm512_loadu_ps(p)
        }
        #[inline(always)]
        unsafe fn load_part(p: *const f32, n: usize) -> __m512 {
            _mm512_maskz_loadu_ps(mask(n), p)
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m512) {
            _mm512_storeu_ps(p, v)
        }
        #[inline(always)]
        unsafe fn store_part(p: *mut f32, v: __m512, n: usize) {
            _mm512_mask_storeu_ps(p, mask(n), v)
        }
        #[inline(always)]
        unsafe fn fma(a: __m512, b: __m512, c: __m512) -> __m512 {
            _mm512_fmadd_ps(a, b, c)
        }
        #[inline(always)]
        unsafe fn mul(a: __m512, b: __m512) -> __m512 {
            _mm512_mul_ps(a, b)
        }
        #[inline(always)]
        unsafe fn sub(a: __m512, b: __m512) -> __m512 {
            _mm512_sub_ps(a, b)
        }
        #[inline(always)]
        unsafe fn max(a: __m512, b: __m512) -> __m512 {
            _mm512_max_ps(a, b)
        }
        #[inline(always)]
        unsafe fn shift_exponent(v: __m512) -> __m512 {
            _mm512_castsi512_ps(_mm512_slli_epi32::<23>(_mm512_castps_si512(v)))
        }
        #[inline(always)]
        unsafe fn where_negative(x: __m512, if_negative: __m512) -> __m512 {
            let negative = _mm512_cmplt_epi32_mask(_mm512_castps_si512(x), _mm512_setzero_si512());
            _mm512_mask_blend_ps(negative, x, if_negative)
        }
        #[inline(always)]
        unsafe fn elu_grad(d: __m512, h: __m512) -> __m512 {
            let damped = _mm512_mul_ps(d, _mm512_add_ps(h, _mm512_set1_ps(1.0)));
            _mm512_mask_blend_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(h, _mm512_setzero_ps()), damped, d)
        }
    }
}

/// Runs `$body` (a generic call over `S: Simd`) with the kernels of `$isa`:
/// through a function compiled for AVX2 and FMA, or portably.
macro_rules! dispatch {
    ($isa:expr, $name:ident, ($($arg:ident: $ty:ty),*), $body:expr) => {{
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn $name($($arg: $ty),*) {
            type S = avx2::Avx2;
            $body
        }
        match $isa.0 {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa` holds `Avx2` or `Avx512` only after
            // `Isa::detect` found the CPU features; the arguments' bounds
            // were checked by the caller.
            IsaKind::Avx2 | IsaKind::Avx512 => unsafe { $name($($arg),*) },
            IsaKind::Portable => {
                type S = Portable;
                // SAFETY: bounds checked by the caller.
                unsafe { $body }
            }
        }
    }};
}

/// The left operand of a product, read in place: `rows` rows of `segs`
/// segments of `width` features each; feature `j` of segment `k` of row
/// `r` is `data[k * seg_stride + r * width + j]`. A Chebyshev basis
/// `(K, nodes, batch, c)` is `K` segments of width `c`, one per term; a
/// node-major block `(nodes, batch, c)` read per patch is `nodes` segments
/// of width `c`, stride `batch * c`; a plain row-major matrix is one segment.
#[derive(Clone, Copy)]
pub struct Seg<'a> {
    /// Every segment's values, laid out as above.
    pub data: &'a [f32],
    /// Segments per row (`K` for a Chebyshev basis, `nodes` for a node-major
    /// block, 1 for a plain matrix).
    pub segs: usize,
    /// Features per segment (also the row stride inside a segment).
    pub width: usize,
    /// Elements from the start of one segment to the next (0 with one
    /// segment).
    pub seg_stride: usize,
}

impl<'a> Seg<'a> {
    /// A row-major matrix of `width` columns.
    pub fn rows(data: &'a [f32], width: usize) -> Self {
        Self { data, segs: 1, width, seg_stride: 0 }
    }

    /// `K` equal blocks of `rows x width` one after another.
    pub fn blocks(data: &'a [f32], segs: usize, rows: usize, width: usize) -> Self {
        Self { data, segs, width, seg_stride: rows * width }
    }

    /// Features per row, `segs * width`: the product's inner dimension.
    pub fn features(&self) -> usize {
        self.segs * self.width
    }

    fn check(&self, rows: usize) {
        if rows > 0 && self.segs > 0 {
            let need = (self.segs - 1) * self.seg_stride + rows * self.width;
            assert!(self.data.len() >= need, "segmented operand: {} values, {need} needed", self.data.len());
        }
    }
}

/// `n` rounded up to whole vectors: the column count of packed right
/// operands and of gradient accumulators.
pub fn padded(n: usize) -> usize {
    n.div_ceil(8) * 8
}

/// `out = act(bias + a * b)`: `a` is `rows x F` ([`Seg`], `F =
/// a.features()`), `b` is `F x padded(n)` row-major with zeros beyond
/// column `n`, `out` is `rows x n` row-major. `bias` (if any) has
/// `padded(n)` values; `elu` applies ELU.
#[allow(clippy::too_many_arguments)]
pub fn dense(isa: Isa, a: Seg, rows: usize, b: &[f32], n: usize, out: &mut [f32], bias: Option<&[f32]>, elu: bool) {
    dense_split(isa, a, rows, b, n, n, out, bias, elu)
}

/// [`dense`] with the output columns split into blocks of `split`
/// (`n / split` of them, `split` dividing `n`): column `q * split + c` of
/// row `r` goes to `out[q * rows * split + r * split + c]`. The output-side
/// convolutions compute all `Y_k = x W_k` in one product this way, each
/// `Y_k` a block of its own; one call per `k` would cost a whole pass over
/// `a` per term, and with three output channels a pass fills three lanes of
/// eight.
#[allow(clippy::too_many_arguments)]
pub fn dense_split(
    isa: Isa,
    a: Seg,
    rows: usize,
    b: &[f32],
    n: usize,
    split: usize,
    out: &mut [f32],
    bias: Option<&[f32]>,
    elu: bool,
) {
    let np = padded(n);
    a.check(rows);
    assert!(split > 0 && n.is_multiple_of(split), "dense: {split} does not divide {n} columns");
    assert_eq!(b.len(), a.features() * np, "dense: right operand");
    assert!(out.len() >= rows * n, "dense: output");
    if let Some(bias) = bias {
        assert_eq!(bias.len(), np, "dense: bias");
    }
    // Where each column of row 0 goes, for blocks that split vectors.
    let offs: Vec<usize> = if split == n || split.is_multiple_of(8) {
        Vec::new()
    } else {
        (0..n).map(|c| c / split * rows * split + c % split).collect()
    };
    let o = Out {
        ptr: out.as_mut_ptr(),
        n,
        split,
        rows,
        offs: if offs.is_empty() { std::ptr::null() } else { offs.as_ptr() },
    };
    let bias = bias.map_or(std::ptr::null(), <[f32]>::as_ptr);
    dispatch!(
        isa,
        dense_avx2,
        (a: Seg, rows: usize, b: &[f32], n: usize, o: Out, bias: *const f32, elu: bool),
        dense_impl::<S>(a, rows, b, n, o, bias, elu)
    )
}

/// Where [`dense_split`] stores (see there); `offs` is null unless the
/// blocks split vectors.
#[derive(Clone, Copy)]
struct Out {
    ptr: *mut f32,
    n: usize,
    split: usize,
    rows: usize,
    offs: *const usize,
}

#[inline(always)]
unsafe fn dense_impl<S: Simd>(a: Seg, rows: usize, b: &[f32], n: usize, o: Out, bias: *const f32, elu: bool) {
    let mut c0 = 0;
    if !o.offs.is_null() {
        // Blocks narrower than a vector (the out layer's 18 columns, six
        // blocks of 3): all of a row's columns in one pass over `a`, three
        // vectors by three rows (three by four spills an accumulator).
        while c0 < n {
            let lanes = (n - c0).min(24);
            let last = lanes - 8 * ((lanes - 1) / 8);
            match lanes.div_ceil(8) {
                1 => dense_cols::<S, 1, 8>(a, rows, b, c0, last, o, bias, elu),
                2 => dense_cols::<S, 2, 6>(a, rows, b, c0, last, o, bias, elu),
                _ => dense_cols::<S, 3, 3>(a, rows, b, c0, last, o, bias, elu),
            }
            c0 += 24;
        }
        return;
    }
    while c0 + 16 <= n {
        dense_cols::<S, 2, 6>(a, rows, b, c0, 8, o, bias, elu);
        c0 += 16;
    }
    if c0 < n {
        let lanes = (n - c0).min(8);
        dense_cols::<S, 1, 8>(a, rows, b, c0, lanes, o, bias, elu);
        c0 += 8;
    }
    if c0 < n {
        dense_cols::<S, 1, 8>(a, rows, b, c0, n - c0, o, bias, elu);
    }
}

/// Columns `c0..c0 + 8 * NV` of [`dense`] (the last vector `lanes` wide),
/// `R` rows at a time.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn dense_cols<S: Simd, const NV: usize, const R: usize>(
    a: Seg,
    rows: usize,
    b: &[f32],
    c0: usize,
    lanes: usize,
    o: Out,
    bias: *const f32,
    elu: bool,
) {
    let mut r0 = 0;
    while r0 + R <= rows {
        dense_tile::<S, NV, R>(a, r0, b, c0, lanes, o, bias, elu);
        r0 += R;
    }
    // The rest in one tile: a product of few rows (a block's patches) is
    // a few tiles, and a row at a time loads a vector of `b` per FMA.
    match rows - r0 {
        0 => {}
        1 => dense_tile::<S, NV, 1>(a, r0, b, c0, lanes, o, bias, elu),
        2 => dense_tile::<S, NV, 2>(a, r0, b, c0, lanes, o, bias, elu),
        3 => dense_tile::<S, NV, 3>(a, r0, b, c0, lanes, o, bias, elu),
        4 => dense_tile::<S, NV, 4>(a, r0, b, c0, lanes, o, bias, elu),
        5 => dense_tile::<S, NV, 5>(a, r0, b, c0, lanes, o, bias, elu),
        6 => dense_tile::<S, NV, 6>(a, r0, b, c0, lanes, o, bias, elu),
        _ => dense_tile::<S, NV, 7>(a, r0, b, c0, lanes, o, bias, elu),
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn dense_tile<S: Simd, const NV: usize, const R: usize>(
    a: Seg,
    r0: usize,
    b: &[f32],
    c0: usize,
    lanes: usize,
    o: Out,
    bias: *const f32,
    elu: bool,
) {
    let np = padded(o.n);
    let mut acc = [[S::zero(); NV]; R];
    if !bias.is_null() {
        for v in 0..NV {
            let bv = S::load(bias.add(c0 + 8 * v));
            acc.iter_mut().for_each(|row| row[v] = bv);
        }
    }
    let (w, ap, bp) = (a.width, a.data.as_ptr(), b.as_ptr());
    for k in 0..a.segs {
        let ak = ap.add(k * a.seg_stride + r0 * w);
        let bk = bp.add(k * w * np + c0);
        for j in 0..w {
            let mut wv = [S::zero(); NV];
            for (v, x) in wv.iter_mut().enumerate() {
                *x = S::load(bk.add(j * np + 8 * v));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let x = S::splat(*ak.add(r * w + j));
                for (acc, &wv) in row.iter_mut().zip(&wv) {
                    *acc = S::fma(x, wv, *acc);
                }
            }
        }
    }
    if o.offs.is_null() {
        // Plain rows (split == n), or blocks of whole vectors.
        for v in 0..NV {
            let col = c0 + 8 * v;
            let at = o.ptr.add(col / o.split * o.rows * o.split + r0 * o.split + col % o.split);
            for (r, row) in acc.iter().enumerate() {
                let x = if elu { S::elu(row[v]) } else { row[v] };
                if v + 1 == NV && lanes < 8 {
                    S::store_part(at.add(r * o.split), x, lanes);
                } else {
                    S::store(at.add(r * o.split), x);
                }
            }
        }
        return;
    }
    if elu {
        for row in acc.iter_mut() {
            for x in row.iter_mut() {
                *x = S::elu(*x);
            }
        }
    }
    // Blocks narrower than a vector: through a buffer. Blocks of three
    // take a tile's rows three values at a time (they are consecutive in
    // the block), others go column by column (each column's rows `split`
    // apart).
    let mut tmp = [[[0f32; 8]; NV]; R];
    for (t, row) in tmp.iter_mut().zip(&acc) {
        for (t, &x) in t.iter_mut().zip(row) {
            S::store(t.as_mut_ptr(), x);
        }
    }
    let cols = 8 * (NV - 1) + lanes;
    let flat = |r: usize| tmp[r].as_ptr() as *const f32;
    if o.split == 3 && c0.is_multiple_of(3) && cols.is_multiple_of(3) {
        for q in (0..cols).step_by(3) {
            let at = o.ptr.add(*o.offs.add(c0 + q) + r0 * 3);
            for r in 0..R {
                std::ptr::copy_nonoverlapping(flat(r).add(q), at.add(3 * r), 3);
            }
        }
        return;
    }
    for l in 0..cols {
        let at = o.ptr.add(*o.offs.add(c0 + l) + r0 * o.split);
        for (r, t) in tmp.iter().enumerate() {
            *at.add(r * o.split) = t[l / 8][l % 8];
        }
    }
}

/// Rows of the left operand [`at_b`] walks per pass over its tiles, so a
/// pass's rows of both operands stay in L1.
const AT_B_ROWS: usize = 48;

/// `c += a^T b`: `a` is `rows x F` ([`Seg`]), `b` is `rows x n` row-major,
/// `c` is `F x padded(n)` (the columns beyond `n` stay as they are).
/// Weight gradients: the reduction runs over the rows (nodes times patches).
pub fn at_b(isa: Isa, a: Seg, rows: usize, b: &[f32], n: usize, c: &mut [f32]) {
    a.check(rows);
    assert!(b.len() >= rows * n, "at_b: right operand");
    assert_eq!(c.len(), a.features() * padded(n), "at_b: accumulator");
    let c = c.as_mut_ptr();
    dispatch!(isa, at_b_avx2, (a: Seg, rows: usize, b: &[f32], n: usize, c: *mut f32), at_b_impl::<S>(a, rows, b, n, c))
}

#[inline(always)]
unsafe fn at_b_impl<S: Simd>(a: Seg, rows: usize, b: &[f32], n: usize, c: *mut f32) {
    // Tiles of features may straddle segments (three-channel bases have
    // segments of 3 features): each feature of a tile has its own offset.
    let feats = a.features();
    let mut r0 = 0;
    while r0 < rows {
        let r1 = (r0 + AT_B_ROWS).min(rows);
        let mut f0 = 0;
        while f0 < feats {
            let ft = match feats - f0 {
                6.. => 6,
                4 | 5 => 4,
                2 | 3 => 2,
                _ => 1,
            };
            match ft {
                6 => at_b_feats::<S, 6>(a, f0, r0, r1, b, n, c),
                4 => at_b_feats::<S, 4>(a, f0, r0, r1, b, n, c),
                2 => at_b_feats::<S, 2>(a, f0, r0, r1, b, n, c),
                _ => at_b_feats::<S, 1>(a, f0, r0, r1, b, n, c),
            }
            f0 += ft;
        }
        r0 = r1;
    }
}

/// Features `f0..f0 + FT`, all columns, rows `r0..r1`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn at_b_feats<S: Simd, const FT: usize>(
    a: Seg,
    f0: usize,
    r0: usize,
    r1: usize,
    b: &[f32],
    n: usize,
    c: *mut f32,
) {
    let off: [usize; FT] = std::array::from_fn(|f| {
        let (k, j) = ((f0 + f) / a.width, (f0 + f) % a.width);
        k * a.seg_stride + j
    });
    let mut c0 = 0;
    while c0 + 16 <= n {
        at_b_tile::<S, FT, 2>(a, &off, f0, r0, r1, b, n, c0, 8, c);
        c0 += 16;
    }
    while c0 < n {
        at_b_tile::<S, FT, 1>(a, &off, f0, r0, r1, b, n, c0, (n - c0).min(8), c);
        c0 += 8;
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn at_b_tile<S: Simd, const FT: usize, const NV: usize>(
    a: Seg,
    off: &[usize; FT],
    f0: usize,
    r0: usize,
    r1: usize,
    b: &[f32],
    n: usize,
    c0: usize,
    lanes: usize,
    c: *mut f32,
) {
    let np = padded(n);
    let mut acc = [[S::zero(); NV]; FT];
    for (f, row) in acc.iter_mut().enumerate() {
        for (v, x) in row.iter_mut().enumerate() {
            *x = S::load(c.add((f0 + f) * np + c0 + 8 * v));
        }
    }
    let w = a.width;
    let ap: [*const f32; FT] = off.map(|o| a.data.as_ptr().add(o));
    let bp = b.as_ptr().add(c0);
    for r in r0..r1 {
        let mut bv = [S::zero(); NV];
        for (v, x) in bv.iter_mut().enumerate() {
            let p = bp.add(r * n + 8 * v);
            *x = if v + 1 == NV && lanes < 8 { S::load_part(p, lanes) } else { S::load(p) };
        }
        for (row, &p) in acc.iter_mut().zip(&ap) {
            let x = S::splat(*p.add(r * w));
            for (acc, &bv) in row.iter_mut().zip(&bv) {
                *acc = S::fma(x, bv, *acc);
            }
        }
    }
    for (f, row) in acc.iter().enumerate() {
        for (v, &x) in row.iter().enumerate() {
            S::store(c.add((f0 + f) * np + c0 + 8 * v), x);
        }
    }
}

/// What a sparse product subtracts: nothing, another buffer, or the
/// output's own previous values (the Chebyshev and Clenshaw recursions
/// overwrite the term two steps back, which only its own row reads).
#[derive(Clone, Copy)]
pub enum Sub<'a> {
    /// `out = scale * A x`.
    None,
    /// `out = scale * A x - sub`.
    Other(&'a [f32]),
    /// `out = scale * A x - out`.
    InPlace,
}

/// The optional parts of a sparse product [`spmm`], which computes
/// `out = act(scale * A x + add + B y - sub)`; `add` is laid out like `out`
/// (the Clenshaw recursion adds a term per step: fused, it saves a pass
/// over the rows), `B y` is a second sparse product onto the same rows
/// (a term that is an unpooled coarse one: fused, the fine term is never
/// stored).
#[derive(Clone, Copy)]
pub struct Extra<'a> {
    /// What is subtracted: nothing, an array laid out like `out`, or `out`
    /// itself ([`Sub`]).
    pub sub: Sub<'a>,
    /// What is added (empty: nothing).
    pub add: &'a [f32],
    /// `B` (with `A`'s rows) and `y` (`B`'s columns as node rows of the
    /// same width), whose product is added, unscaled.
    pub product: Option<(&'a Csr, &'a [f32])>,
    /// Whether `act` is ELU (else the identity).
    pub elu: bool,
}

impl Extra<'_> {
    /// No subtraction, addition or ELU: `out = scale * A x`.
    pub const NONE: Extra<'static> = Extra { sub: Sub::None, add: &[], product: None, elu: false };
}

/// `out_i = act(scale * sum_j A_ij x_j - sub_i + add_i + sum_j B_ij y_j)` over node rows of
/// `width` values (node-major blocks: every patch and channel of a node).
/// Each row goes by chunks of 64 values and one chunk for the rest, each
/// chunk in registers through all of the row's entries.
pub fn spmm(isa: Isa, m: &Csr, x: &[f32], width: usize, out: &mut [f32], scale: f32, extra: Extra) {
    let len = m.rows() * width;
    assert!(x.len() >= m.cols() * width, "spmm: input");
    assert!(out.len() >= len, "spmm: output");
    let out = out.as_mut_ptr();
    let sub = match extra.sub {
        Sub::None => std::ptr::null(),
        Sub::Other(s) => {
            assert!(s.len() >= len, "spmm: subtrahend");
            s.as_ptr()
        }
        // Each chunk of a row reads its subtrahend before it stores.
        Sub::InPlace => out as *const f32,
    };
    let add = if extra.add.is_empty() {
        std::ptr::null()
    } else {
        assert!(extra.add.len() >= len, "spmm: addend");
        extra.add.as_ptr()
    };
    if let Some((b, y)) = extra.product {
        assert_eq!(b.rows(), m.rows(), "spmm: rows of the second product");
        assert!(y.len() >= b.cols() * width, "spmm: input of the second product");
    }
    let (elu, product) = (extra.elu, extra.product);
    #[cfg(target_arch = "x86_64")]
    if isa.is_avx512() {
        #[target_feature(enable = "avx2,fma,avx512f")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn spmm_avx512(
            m: &Csr,
            x: &[f32],
            width: usize,
            out: *mut f32,
            scale: f32,
            sub: *const f32,
            add: *const f32,
            product: Option<(&Csr, &[f32])>,
            elu: bool,
        ) {
            spmm_impl::<avx2::Avx2, avx512::Avx512>(m, x, width, out, scale, sub, add, product, elu)
        }
        // SAFETY: `Isa::detect` found AVX2, FMA and AVX-512F; bounds checked above.
        return unsafe { spmm_avx512(m, x, width, out, scale, sub, add, product, elu) };
    }
    dispatch!(
        isa,
        spmm_avx2,
        (
            m: &Csr,
            x: &[f32],
            width: usize,
            out: *mut f32,
            scale: f32,
            sub: *const f32,
            add: *const f32,
            product: Option<(&Csr, &[f32])>,
            elu: bool
        ),
        spmm_impl::<S, S>(m, x, width, out, scale, sub, add, product, elu)
    )
}

/// `S` has eight lanes; `W`, where it has more, takes a row's whole
/// chunks of eight of its vectors first (AVX-512: 128 values).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn spmm_impl<S: Simd, W: Simd>(
    m: &Csr,
    x: &[f32],
    width: usize,
    out: *mut f32,
    scale: f32,
    sub: *const f32,
    add: *const f32,
    product: Option<(&Csr, &[f32])>,
    elu: bool,
) {
    const { assert!(S::LANES == 8, "a row's rest goes in vectors of eight") };
    // Row by row, each row in chunks of eight vectors: each vector is a
    // chain of dependent FMAs over the row's entries, and with fewer the
    // FMA latency, not the throughput, sets the pace. The rest of the row
    // is one chunk. (Chunk by chunk over all rows, for L1 reuse of the
    // neighbours' values, is slower on the top level's 256-value rows.)
    let row = |p: *const f32, i: usize| if p.is_null() { p } else { p.add(i * width) };
    // The values times `scale`, once: each entry is then a broadcast load
    // (no multiply per entry and chunk). Doubling is exact, so `2 A` from
    // the matrix is the same, bit for bit, as the product scaled here.
    let scaled: Vec<f32>;
    let values = if scale == 1.0 {
        m.values()
    } else if scale == 2.0 {
        m.doubled()
    } else {
        scaled = m.values().iter().map(|v| scale * v).collect();
        &scaled
    };
    for i in 0..m.rows() {
        let (cols, range) = m.row_range(i);
        let vals = &values[range];
        let (o, s, a) = (out.add(i * width), row(sub, i), row(add, i));
        let e: (&[u32], &[f32]) = (&[], &[]);
        let (b, y) = product.map_or((e, std::ptr::null()), |(b, y)| (b.row_parts(i), y.as_ptr()));
        let p = Second { cols: b.0, vals: b.1, y };
        let mut j = 0;
        // Sixteen lanes a register: half the instructions, and twice the
        // values in flight for the same scheduler entries (a row's
        // neighbours come from L2, and their latency sets the pace).
        let wide = 8 * W::LANES;
        while W::LANES > S::LANES && j + wide <= width {
            spmm_chunk::<W, 8, false>(cols, vals, x, width, j, W::LANES, wide - W::LANES, s, a, p, elu, o);
            j += wide;
        }
        while j + 64 <= width {
            spmm_chunk::<S, 8, false>(cols, vals, x, width, j, 8, 56, s, a, p, elu, o);
            j += 64;
        }
        let rest = width - j;
        let nv = rest.div_ceil(8);
        // A rest of more than a vector but not whole vectors: its last
        // vector ends at the row's end, overlapping the one before, whose
        // lanes it computes again the same way (so both store the same
        // values, and each reads its subtrahend before either stores).
        // Masked loads and above all a masked store cost more on AMD's cores.
        let (lanes, last) = match rest % 8 {
            0 => (8, 8 * nv.max(1) - 8),
            _ if rest > 8 => (8, rest - 8),
            part => (part, 0),
        };
        // Whole vectors (the usual case) without a test per load.
        macro_rules! rest {
            ($part:literal) => {
                match nv {
                    0 => {}
                    1 => spmm_chunk::<S, 1, $part>(cols, vals, x, width, j, lanes, last, s, a, p, elu, o),
                    2 => spmm_chunk::<S, 2, $part>(cols, vals, x, width, j, lanes, last, s, a, p, elu, o),
                    3 => spmm_chunk::<S, 3, $part>(cols, vals, x, width, j, lanes, last, s, a, p, elu, o),
                    4 => spmm_chunk::<S, 4, $part>(cols, vals, x, width, j, lanes, last, s, a, p, elu, o),
                    5 => spmm_chunk::<S, 5, $part>(cols, vals, x, width, j, lanes, last, s, a, p, elu, o),
                    6 => spmm_chunk::<S, 6, $part>(cols, vals, x, width, j, lanes, last, s, a, p, elu, o),
                    7 => spmm_chunk::<S, 7, $part>(cols, vals, x, width, j, lanes, last, s, a, p, elu, o),
                    _ => spmm_chunk::<S, 8, $part>(cols, vals, x, width, j, lanes, last, s, a, p, elu, o),
                }
            };
        }
        if lanes == 8 {
            rest!(false)
        } else {
            rest!(true)
        }
    }
}

/// A row of the second product of [`spmm`] (no entries without one).
#[derive(Clone, Copy)]
struct Second<'a> {
    cols: &'a [u32],
    vals: &'a [f32],
    y: *const f32,
}

/// One chunk of `NV` vectors of a row of [`spmm`] from value `j` on, the
/// last vector at `last` and `lanes` wide (`PART`: fewer than `S::LANES`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn spmm_chunk<S: Simd, const NV: usize, const PART: bool>(
    cols: &[u32],
    vals: &[f32],
    x: &[f32],
    width: usize,
    j: usize,
    lanes: usize,
    last: usize,
    sub: *const f32,
    add: *const f32,
    second: Second,
    elu: bool,
    o: *mut f32,
) {
    let part = |v: usize| PART && v + 1 == NV;
    let at = |v: usize| if v + 1 == NV { last } else { S::LANES * v };
    let load = |p: *const f32, v: usize| if part(v) { S::load_part(p, lanes) } else { S::load(p) };
    let mut acc = [S::zero(); NV];
    if !add.is_null() {
        for (v, a) in acc.iter_mut().enumerate() {
            *a = load(add.add(j + at(v)), v);
        }
    }
    for (&c, &val) in second.cols.iter().zip(second.vals) {
        let val = S::splat(val);
        let yr = second.y.add(c as usize * width + j);
        for (v, a) in acc.iter_mut().enumerate() {
            *a = S::fma(val, load(yr.add(at(v)), v), *a);
        }
    }
    if !sub.is_null() {
        for (v, a) in acc.iter_mut().enumerate() {
            *a = S::sub(*a, load(sub.add(j + at(v)), v));
        }
    }
    let xp = x.as_ptr();
    for (&c, &val) in cols.iter().zip(vals) {
        let val = S::splat(val);
        let xr = xp.add(c as usize * width + j);
        for (v, a) in acc.iter_mut().enumerate() {
            *a = S::fma(val, load(xr.add(at(v)), v), *a);
        }
    }
    for (v, &a) in acc.iter().enumerate() {
        let a = if elu { S::elu(a) } else { a };
        if part(v) {
            S::store_part(o.add(j + at(v)), a, lanes);
        } else {
            S::store(o.add(j + at(v)), a);
        }
    }
}

/// `d = d * elu'(z)` from the ELU's output `h = elu(z)`, in place.
pub fn elu_grad(isa: Isa, d: &mut [f32], h: &[f32]) {
    assert!(h.len() >= d.len(), "elu_grad: outputs");
    dispatch!(isa, elu_grad_avx2, (d: &mut [f32], h: &[f32]), elu_grad_impl::<S>(d, h))
}

#[inline(always)]
unsafe fn elu_grad_impl<S: Simd>(d: &mut [f32], h: &[f32]) {
    let (dp, hp, len) = (d.as_mut_ptr(), h.as_ptr(), d.len());
    let mut i = 0;
    while i < len {
        let lanes = (len - i).min(8);
        if lanes == 8 {
            S::store(dp.add(i), S::elu_grad(S::load(dp.add(i)), S::load(hp.add(i))));
        } else {
            let g = S::elu_grad(S::load_part(dp.add(i), lanes), S::load_part(hp.add(i), lanes));
            S::store_part(dp.add(i), g, lanes);
        }
        i += 8;
    }
}

/// `sums[c] += sum over rows of v[row * channels + c]`: bias gradients.
pub fn col_sums(isa: Isa, v: &[f32], channels: usize, sums: &mut [f32]) {
    assert_eq!(sums.len(), channels, "col_sums: sums");
    assert_eq!(v.len() % channels.max(1), 0, "col_sums: whole rows");
    dispatch!(isa, col_sums_avx2, (v: &[f32], channels: usize, sums: &mut [f32]), {
        col_sums_impl::<S>(v, channels, sums)
    })
}

#[inline(always)]
unsafe fn col_sums_impl<S: Simd>(v: &[f32], channels: usize, sums: &mut [f32]) {
    // Plain loops: compiled inside the AVX2 function, LLVM vectorises them.
    for row in v.chunks_exact(channels) {
        sums.iter_mut().zip(row).for_each(|(s, x)| *s += x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n).map(|i| (((i * 37 + seed * 101) % 211) as f32 / 105.0 - 1.0) * 0.9).collect()
    }

    fn isas() -> Vec<Isa> {
        let mut v = vec![Isa::portable()];
        if Isa::detect().is_avx2() {
            v.push(Isa::detect().without_avx512());
        }
        if Isa::detect().is_avx512() {
            v.push(Isa::detect());
        }
        v
    }

    #[test]
    fn avx512_sparse_products_are_the_avx2_ones() {
        let (fast, avx) = (Isa::detect(), Isa::detect().without_avx512());
        if !fast.is_avx512() {
            return;
        }
        let (l, u) = (super::super::graph::cheb_laplacian(11), super::super::graph::top_unpool(2));
        for width in [128, 200, 256, 312, 48] {
            let x = values(l.cols() * width, 17);
            let y = values(u.cols() * width, 18);
            let s = values(l.rows() * width, 19);
            let add = values(l.rows() * width, 20);
            for (scale, elu) in [(1.0, false), (2.0, true), (0.5, true)] {
                let extras = [
                    Extra::NONE,
                    Extra { sub: Sub::InPlace, product: Some((&u, &y)), elu, ..Extra::NONE },
                    Extra { sub: Sub::Other(&s), add: &add, elu, ..Extra::NONE },
                ];
                for (e, extra) in extras.into_iter().enumerate() {
                    let (mut a, mut b) = (s.clone(), s.clone());
                    spmm(fast, &l, &x, width, &mut a, scale, extra);
                    spmm(avx, &l, &x, width, &mut b, scale, extra);
                    let same = a.iter().zip(&b).all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same, "width {width}, scale {scale}, extra {e}");
                    assert!(a.iter().any(|&v| v < -0.1) && a.iter().any(|&v| v > 0.1), "both signs");
                }
            }
        }
    }

    fn close(got: &[f32], want: &[f32], tol: f32, what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        for (i, (a, b)) in got.iter().zip(want).enumerate() {
            assert!((a - b).abs() <= tol * (1.0 + b.abs()), "{what}[{i}]: {a} vs {b}");
        }
    }

    /// Reference: element (r, f) of a segmented operand.
    fn seg_at(a: &Seg, r: usize, f: usize) -> f32 {
        let (k, j) = (f / a.width, f % a.width);
        a.data[k * a.seg_stride + r * a.width + j]
    }

    fn check_elu<const FMA: bool>() {
        let mut worst = 0f64;
        let mut x = -88.0f32;
        while x < 3.0 {
            let want = if x > 0.0 { x as f64 } else { (x as f64).exp_m1() };
            let got = elu::<FMA>(x) as f64;
            worst = worst.max((got - want).abs() / want.abs().max(1e-30));
            x += 0.00137;
        }
        for x in [-1e-3f32, -1e-6, -1e-20, -0.3465, -0.3467] {
            let (want, got) = ((x as f64).exp_m1(), elu::<FMA>(x) as f64);
            worst = worst.max((got - want).abs() / want.abs());
        }
        assert!(worst < 4e-7, "worst relative error {worst:e}");
        assert_eq!(elu::<FMA>(0.0), 0.0);
        assert_eq!(elu::<FMA>(-1000.0), -1.0);
        assert_eq!(elu::<FMA>(2.5), 2.5);
    }

    #[test]
    fn fast_elu_matches_exp_m1() {
        check_elu::<false>();
        check_elu::<true>();
    }

    /// Every lane operation of `S` on `xs` (whole vectors and parts):
    /// ELU, its gradient, and a partial load and store of each length.
    unsafe fn lane_ops<S: Simd>(xs: &[f32]) -> Vec<f32> {
        let mut out = Vec::new();
        let mut buf = [0f32; 16];
        for c in xs.chunks(S::LANES) {
            let mut lane = [0f32; 16];
            lane[..c.len()].copy_from_slice(c);
            let v = S::load(lane.as_ptr());
            S::store(buf.as_mut_ptr(), S::elu(v));
            out.extend_from_slice(&buf[..S::LANES]);
            S::store(buf.as_mut_ptr(), S::elu_grad(S::splat(0.75), S::elu(v)));
            out.extend_from_slice(&buf[..S::LANES]);
            let n = c.len() % S::LANES;
            buf = [9.0; 16];
            S::store_part(buf.as_mut_ptr(), S::load_part(lane.as_ptr(), n), n);
            out.extend_from_slice(&buf[..S::LANES]);
        }
        out
    }

    /// What every lane operation must give: the scalar ELU (fused as
    /// `FMA`), its gradient, and partial stores that leave the rest alone.
    fn lane_ops_wanted<const FMA: bool>(xs: &[f32], lanes: usize) -> Vec<f32> {
        let mut out = Vec::new();
        for c in xs.chunks(lanes) {
            let mut lane = vec![0f32; lanes];
            lane[..c.len()].copy_from_slice(c);
            out.extend(lane.iter().map(|&x| elu::<FMA>(x)));
            out.extend(lane.iter().map(|&x| {
                let h = elu::<FMA>(x);
                if h > 0.0 {
                    0.75
                } else {
                    0.75 * (h + 1.0)
                }
            }));
            let n = c.len() % lanes;
            out.extend((0..lanes).map(|i| if i < n { lane[i] } else { 9.0 }));
        }
        out
    }

    #[test]
    fn every_isa_computes_the_scalar_elu_bit_for_bit() {
        // Chunks of every length from 1 to 16 at the end (a part of each).
        let xs: Vec<f32> = (0..40_000)
            .map(|i| -90.0 + i as f32 * 0.00231)
            .chain([0.0, -0.0, 1e-30, -1e-30, f32::MIN_POSITIVE, -87.5, 88.0, f32::NAN])
            .collect();
        let same = |got: &[f32], want: &[f32], isa: &str| {
            assert_eq!(got.len(), want.len(), "{isa}");
            for (i, (g, w)) in got.iter().zip(want).enumerate() {
                // A NaN stays one (its payload may differ).
                assert!(g.to_bits() == w.to_bits() || g.is_nan() && w.is_nan(), "{isa}: value {i}: {g} vs {w}");
            }
        };
        for cut in [xs.len(), xs.len() - 3, xs.len() - 11] {
            let xs = &xs[..cut];
            // SAFETY: plain arrays.
            same(&unsafe { lane_ops::<Portable>(xs) }, &lane_ops_wanted::<false>(xs, 8), "portable");
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2_ops(xs: &[f32]) -> Vec<f32> {
                    lane_ops::<avx2::Avx2>(xs)
                }
                #[target_feature(enable = "avx2,fma,avx512f")]
                unsafe fn avx512_ops(xs: &[f32]) -> Vec<f32> {
                    lane_ops::<avx512::Avx512>(xs)
                }
                if Isa::detect().is_avx2() {
                    // SAFETY: the CPU has the features.
                    same(&unsafe { avx2_ops(xs) }, &lane_ops_wanted::<true>(xs, 8), "avx2");
                }
                if Isa::detect().is_avx512() {
                    // SAFETY: as above.
                    same(&unsafe { avx512_ops(xs) }, &lane_ops_wanted::<true>(xs, 16), "avx512");
                }
            }
        }
    }

    #[test]
    fn sparse_and_dense_products_by_hand() {
        for isa in isas() {
            // [[1, 2], [0, 3]] on two patches of 2 nodes x 1 channel, node-major:
            // node 0 holds (1, 2), node 1 holds (10, 20).
            let m = Csr::from_rows(2, vec![vec![(0, 1.0), (1, 2.0)], vec![(1, 3.0)]]);
            let mut out = vec![0f32; 4];
            spmm(isa, &m, &[1.0, 2.0, 10.0, 20.0], 2, &mut out, 1.0, Extra::NONE);
            assert_eq!(out, vec![21.0, 42.0, 30.0, 60.0]);
            // Scaled, minus `sub`.
            let ones = [1.0; 4];
            spmm(isa, &m, &[1.0, 2.0, 10.0, 20.0], 2, &mut out, 2.0, Extra { sub: Sub::Other(&ones), ..Extra::NONE });
            assert_eq!(out, vec![41.0, 83.0, 59.0, 119.0]);
            // Another scale than 1 or 2 (the values scaled on the way).
            spmm(isa, &m, &[1.0, 2.0, 10.0, 20.0], 2, &mut out, 0.5, Extra::NONE);
            assert_eq!(out, vec![10.5, 21.0, 15.0, 30.0]);
            // a = [[1, 2, 3], [4, 5, 6]] (2x3), b = [[1, 0], [0, 1], [1, 1]] (3x2).
            let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
            let pad = |m: &[f32], cols: usize| -> Vec<f32> {
                m.chunks(cols).flat_map(|r| (0..padded(cols)).map(|c| r.get(c).copied().unwrap_or(0.0))).collect()
            };
            let b = [1.0, 0.0, 0.0, 1.0, 1.0, 1.0];
            let mut out = [0f32; 4];
            dense(isa, Seg::rows(&a, 3), 2, &pad(&b, 2), 2, &mut out, None, false);
            assert_eq!(out, [4.0, 5.0, 10.0, 11.0]);
            // a^T a is 3x3.
            let mut ata = vec![0f32; 3 * padded(3)];
            at_b(isa, Seg::rows(&a, 3), 2, &a, 3, &mut ata);
            let ata: Vec<f32> = ata.chunks(padded(3)).flat_map(|r| r[..3].to_vec()).collect();
            assert_eq!(ata, [17.0, 22.0, 27.0, 22.0, 29.0, 36.0, 27.0, 36.0, 45.0]);
            // Accumulating onto ones: c += b^T a^T (2x2).
            let at = [1.0, 4.0, 2.0, 5.0, 3.0, 6.0];
            let mut acc = pad(&[1.0; 4], 2);
            at_b(isa, Seg::rows(&b, 2), 3, &at, 2, &mut acc);
            let acc: Vec<f32> = acc.chunks(padded(2)).flat_map(|r| r[..2].to_vec()).collect();
            assert_eq!(acc, [5.0, 11.0, 6.0, 12.0]);
        }
    }

    #[test]
    fn dense_matches_a_reference_for_every_column_count() {
        for isa in isas() {
            for (segs, width, rows, n) in [(6, 3, 37, 16), (3, 5, 13, 3), (2, 16, 20, 32), (1, 7, 9, 18), (4, 2, 7, 41)]
            {
                let data = values(segs * rows * width + 5, 1);
                let a = Seg { data: &data, segs, width, seg_stride: rows * width + 1 };
                let f = segs * width;
                let np = padded(n);
                let mut b = values(f * np, 2);
                b.iter_mut().enumerate().filter(|(i, _)| i % np >= n).for_each(|(_, x)| *x = 0.0);
                let bias = values(np, 3);
                for elu in [false, true] {
                    let mut out = vec![f32::NAN; rows * n + 3];
                    dense(isa, a, rows, &b, n, &mut out, Some(&bias), elu);
                    let want: Vec<f32> = (0..rows * n)
                        .map(|i| {
                            let (r, c) = (i / n, i % n);
                            let z = bias[c] + (0..f).map(|f| seg_at(&a, r, f) * b[f * np + c]).sum::<f32>();
                            if elu && z <= 0.0 {
                                (z as f64).exp_m1() as f32
                            } else {
                                z
                            }
                        })
                        .collect();
                    close(&out[..rows * n], &want, 1e-5, "dense");
                    assert!(out[rows * n..].iter().all(|x| x.is_nan()), "dense wrote past its output");
                }
            }
        }
    }

    #[test]
    fn dense_split_writes_blocks() {
        for isa in isas() {
            for (split, blocks) in [(3, 6), (16, 3), (5, 2), (8, 4)] {
                let (rows, n, f) = (29, split * blocks, 7);
                let data = values(rows * f, 12);
                let a = Seg::rows(&data, f);
                let mut b = values(f * padded(n), 13);
                b.iter_mut().enumerate().filter(|(i, _)| i % padded(n) >= n).for_each(|(_, x)| *x = 0.0);
                let (mut plain, mut split_out) = (vec![0f32; rows * n], vec![0f32; rows * n]);
                dense(isa, a, rows, &b, n, &mut plain, None, false);
                dense_split(isa, a, rows, &b, n, split, &mut split_out, None, false);
                for r in 0..rows {
                    for c in 0..n {
                        let got = split_out[c / split * rows * split + r * split + c % split];
                        assert_eq!(got, plain[r * n + c], "split {split}: row {r} column {c}");
                    }
                }
            }
        }
    }

    #[test]
    fn at_b_matches_a_reference() {
        for isa in isas() {
            for (segs, width, rows, n) in [(6, 3, 100, 16), (2, 16, 77, 32), (1, 13, 5, 3), (3, 7, 60, 21)] {
                let data = values(segs * rows * width, 4);
                let a = Seg::blocks(&data, segs, rows, width);
                let b = values(rows * n, 5);
                let np = padded(n);
                let start = values(a.features() * np, 6);
                let mut c = start.clone();
                at_b(isa, a, rows, &b, n, &mut c);
                for f in 0..a.features() {
                    for col in 0..np {
                        let add =
                            if col < n { (0..rows).map(|r| seg_at(&a, r, f) * b[r * n + col]).sum() } else { 0.0 };
                        let want = start[f * np + col] + add;
                        let got = c[f * np + col];
                        assert!((got - want).abs() <= 1e-4 * (1.0 + want.abs()), "c[{f},{col}] {got} vs {want}");
                    }
                }
            }
        }
    }

    #[test]
    fn spmm_adds_a_second_product_as_a_stored_term() {
        // The unpooling of the decoder fused into a step: `2 L x - s + U y`
        // in one pass is the same, bit for bit, as `U y` stored and added.
        let (l, u) = (super::super::graph::cheb_laplacian(11), super::super::graph::top_unpool(2));
        assert_eq!(l.rows(), u.rows());
        for isa in isas() {
            for width in [3, 16, 45, 70] {
                let x = values(l.cols() * width, 14);
                let y = values(u.cols() * width, 15);
                let s = values(l.rows() * width, 16);
                let mut term = vec![0f32; u.rows() * width];
                spmm(isa, &u, &y, width, &mut term, 1.0, Extra::NONE);
                for elu in [false, true] {
                    let mut want = s.clone();
                    spmm(
                        isa,
                        &l,
                        &x,
                        width,
                        &mut want,
                        2.0,
                        Extra { sub: Sub::InPlace, add: &term, elu, ..Extra::NONE },
                    );
                    let mut got = s.clone();
                    let fused = Extra { sub: Sub::InPlace, product: Some((&u, &y)), elu, ..Extra::NONE };
                    spmm(isa, &l, &x, width, &mut got, 2.0, fused);
                    assert_eq!(got, want, "width {width}, elu {elu}");
                }
                // And against the dense matrices.
                let (ld, ud) = (l.to_dense(), u.to_dense());
                let mut got = vec![0f32; l.rows() * width];
                spmm(isa, &l, &x, width, &mut got, 1.0, Extra { product: Some((&u, &y)), ..Extra::NONE });
                let want: Vec<f32> = (0..l.rows() * width)
                    .map(|i| {
                        let (r, c) = (i / width, i % width);
                        let lx: f32 = (0..l.cols()).map(|j| ld[r][j] * x[j * width + c]).sum();
                        let uy: f32 = (0..u.cols()).map(|j| ud[r][j] * y[j * width + c]).sum();
                        lx + uy
                    })
                    .collect();
                close(&got, &want, 1e-5, "spmm with a second product");
            }
        }
    }

    #[test]
    fn spmm_matches_the_dense_product_and_subtracts_in_place() {
        let m = super::super::graph::cheb_laplacian(6);
        let d = m.to_dense();
        for isa in isas() {
            for width in [3, 8, 45, 64, 70] {
                let x = values(m.cols() * width, 7);
                let s = values(m.rows() * width, 8);
                let want: Vec<f32> = (0..m.rows() * width)
                    .map(|i| {
                        let (r, c) = (i / width, i % width);
                        2.0 * (0..m.cols()).map(|j| d[r][j] * x[j * width + c]).sum::<f32>() - s[i]
                    })
                    .collect();
                let mut out = vec![0f32; m.rows() * width];
                spmm(isa, &m, &x, width, &mut out, 2.0, Extra { sub: Sub::Other(&s), ..Extra::NONE });
                close(&out, &want, 1e-5, "spmm");
                let mut inplace = s.clone();
                spmm(isa, &m, &x, width, &mut inplace, 2.0, Extra { sub: Sub::InPlace, ..Extra::NONE });
                close(&inplace, &want, 1e-5, "spmm in place");
                // Plus a term, through the ELU.
                let add = values(m.rows() * width, 9);
                spmm(
                    isa,
                    &m,
                    &x,
                    width,
                    &mut out,
                    2.0,
                    Extra { sub: Sub::Other(&s), add: &add, elu: true, ..Extra::NONE },
                );
                let want: Vec<f32> = want
                    .iter()
                    .zip(&add)
                    .map(|(w, a)| w + a)
                    .map(|z| if z > 0.0 { z } else { (z as f64).exp_m1() as f32 })
                    .collect();
                close(&out, &want, 1e-5, "spmm with a term and ELU");
            }
        }
    }

    #[test]
    fn portable_and_avx2_kernels_agree() {
        let (avx, port) = (Isa::detect(), Isa::portable());
        if !avx.is_avx2() {
            return;
        }
        let (rows, n) = (300, 24);
        let data = values(6 * rows * 16, 9);
        let a = Seg::blocks(&data, 6, rows, 16);
        let b = values(96 * n, 10);
        let bias = values(n, 11);
        let (mut o1, mut o2) = (vec![0f32; rows * n], vec![0f32; rows * n]);
        dense(avx, a, rows, &b, n, &mut o1, Some(&bias), true);
        dense(port, a, rows, &b, n, &mut o2, Some(&bias), true);
        close(&o1, &o2, 1e-5, "dense avx2 vs portable");
        let h1 = o1.clone();
        let (mut g1, mut g2) = (o2.clone(), o2.clone());
        elu_grad(avx, &mut g1, &h1);
        elu_grad(port, &mut g2, &h1);
        assert_eq!(g1, g2, "elu_grad");
        let (mut s1, mut s2) = (vec![0f32; n], vec![0f32; n]);
        col_sums(avx, &o1, n, &mut s1);
        col_sums(port, &o1, n, &mut s2);
        assert_eq!(s1, s2, "col_sums");
    }
}

#[cfg(test)]
mod speed {
    use super::*;

    /// `cargo test --release --lib kernels::speed -- --ignored --nocapture`:
    /// GFLOP/s of the products at the shapes of the paper's network (one
    /// block of 16 patches), fastest of many runs.
    #[test]
    #[ignore]
    fn product_rates() {
        let isa = Isa::detect();
        let best = |f: &mut dyn FnMut()| {
            (0..200)
                .map(|_| {
                    let t = std::time::Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min)
        };
        for (nodes, width) in [(23usize, 256usize), (23, 48), (12, 512)] {
            let m = super::super::graph::cheb_laplacian(nodes);
            let x = vec![0.5f32; m.cols() * width];
            let mut o = vec![0.5f32; m.rows() * width];
            let t = best(&mut || spmm(isa, &m, &x, width, &mut o, 2.0, Extra { sub: Sub::InPlace, ..Extra::NONE }));
            eprintln!(
                "spmm {} rows x {width}: {:.1} us, {:.1} GFLOP/s",
                m.rows(),
                t * 1e6,
                2.0 * (m.nnz() * width) as f64 / t * 1e-9
            );
        }
        // A decoder step of dec1: the Laplacian of the top level and the
        // unpooling of a coarse term as the second product.
        let (m, u, width) = (super::super::graph::cheb_laplacian(23), super::super::graph::top_unpool(4), 256);
        let (x, y) = (vec![0.5f32; m.cols() * width], vec![0.25f32; u.cols() * width]);
        let mut o = vec![0.5f32; m.rows() * width];
        let step = Extra { sub: Sub::InPlace, product: Some((&u, &y)), ..Extra::NONE };
        let t = best(&mut || spmm(isa, &m, &x, width, &mut o, 2.0, step));
        let flops = 2.0 * ((m.nnz() + u.nnz()) * width) as f64;
        eprintln!("spmm {} rows x {width} + unpooling: {:.1} us, {:.1} GFLOP/s", m.rows(), t * 1e6, flops / t * 1e-9);
        for (what, segs, width, rows, n, split) in [
            ("folded dec", 1, 10, 16, 2496, 32),
            ("dec1 Y_k", 1, 32, 1248, 16, 16),
            ("enc1 fwd", 6, 3, 4416, 16, 16),
            ("enc2 fwd", 6, 16, 1248, 32, 32),
            ("dec2 fwd", 6, 32, 1248, 32, 32),
            ("dec1 fwd", 1, 32, 4416, 96, 16),
            ("out fwd", 1, 16, 4416, 18, 3),
            ("enc2 dT/k", 1, 32, 1248, 16, 16),
            ("dec2 dT/k", 1, 32, 1248, 32, 32),
            ("dec1 dx", 6, 16, 4416, 32, 32),
            ("out dx", 6, 3, 4416, 16, 16),
        ] {
            let data = vec![0.5f32; segs * rows * width];
            let a = Seg::blocks(&data, segs, rows, width);
            let b = vec![0.25f32; segs * width * padded(n)];
            let mut out = vec![0f32; rows * n];
            let t = best(&mut || dense_split(isa, a, rows, &b, n, split, &mut out, None, false));
            let mut c = vec![0f32; segs * width * padded(n)];
            let tb = best(&mut || at_b(isa, a, rows, &out, n, &mut c));
            let flops = 2.0 * (rows * segs * width * n) as f64;
            eprintln!(
                "{what:<12} dense {:6.1} us {:6.1} GFLOP/s   at_b {:6.1} us {:6.1} GFLOP/s",
                t * 1e6,
                flops / t * 1e-9,
                tb * 1e6,
                flops / tb * 1e-9
            );
        }
    }
}
