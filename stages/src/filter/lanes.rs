//! Lane-parallel kernels of the particle filter's update and of the weighted moments.
//!
//! Layout: the filter keeps its particles, besides the row-major copy it publishes, in
//! blocks of [`LANES`] particles ([`to_blocks`]: per block, for each of the `D` components,
//! the values of the block's particles; the last block padded with zeros), one contiguous
//! stream that the loops read a register at a time.
//!
//! Sums: every sum over the particles is kept as [`LANES`] partial sums (particle `p` goes
//! to lane `p mod LANES`, in particle order), combined in one fixed order at the end
//! ([`lane_sum`]). Why: IEEE addition is not associative, so a compiler never turns a
//! sequential sum into a vector one by itself; written per lane, the loops vectorise with
//! plain SSE2 (the x86-64 baseline), and [`run_on`] runs the same code compiled for AVX2
//! or AVX-512 where the CPU has them (detected at run time), as the caller's [`Isa`] asks. The kernels use only
//! `+ − × ÷`, comparisons and bit operations, never a fused multiply-add, so every
//! instruction set gives the same bits: the results depend on the data and on [`LANES`],
//! not on the machine (tested). They differ from a sequential sum in the last bits.
//!
//! `exp` is [`exp_lanes`] (branch-free, vectorisable, within 1 ulp of `f64::exp`), not the C
//! library's scalar call, which was a third of an update's time.
//!
//! The update ([`Update`]): one pass over the blocks computes `φᵀθ`, the log-likelihood, the
//! new log weights and log targets, the unnormalised weights `e^lw` and their moments; a
//! second, light pass over the weights normalises them ([`Rescale`]).

use crate::sensor::{Outcome, SensorModel};

/// Particles per chunk, and partial sums per reduction: one AVX-512 register of `f64`,
/// two AVX2 or four SSE2 registers.
pub const LANES: usize = 8;

/// One value per lane.
pub type Lanes = [f64; LANES];

/// A computation that [`run_on`] runs compiled for a given instruction set.
///
/// `run` must be `#[inline(always)]` (and so must everything it calls that should use the
/// wider registers): it is inlined into functions compiled with the target features. `W` is
/// the number of `f64` in one register of that instruction set (2 for SSE2, 4 for AVX2, 8
/// for AVX-512): kernels use it to size register-hungry loops (the exponential runs `W`
/// lanes at a time), never to change which values are combined in which order, so it
/// changes the speed and not the results.
pub trait Kernel {
    /// What the kernel returns.
    type Output;
    /// Runs it with registers of `W` values.
    fn run<const W: usize>(self) -> Self::Output;
}

/// The instruction set the kernels are compiled for, chosen by whoever builds the filter
/// ([`crate::filter::particle::ParticleFilter::with_isa`]); [`Isa::best`] by default.
///
/// Every choice gives the same bits (module docs): the choice changes the speed only, so
/// that each path can be measured and that claim tested. Ordered worst to best.
///
/// ```
/// use aod_stages::filter::Isa;
/// let best = Isa::best();
/// assert!(best.is_supported());
/// assert!(Isa::ALL.iter().filter(|i| i.is_supported()).all(|i| *i <= best));
/// assert_eq!(Isa::Baseline.name(), "baseline");
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// The target's baseline (SSE2 on x86-64): every CPU of the target has it.
    Baseline,
    /// AVX2 (x86-64 only).
    Avx2,
    /// AVX-512F (x86-64 only).
    Avx512,
}

impl Isa {
    /// Every instruction set, worst first.
    pub const ALL: [Isa; 3] = [Isa::Baseline, Isa::Avx2, Isa::Avx512];

    /// The best instruction set this CPU has, detected once per process.
    pub fn best() -> Isa {
        static BEST: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *BEST.get_or_init(detected)
    }

    /// Whether this CPU can run kernels compiled for `self`.
    pub fn is_supported(self) -> bool {
        self <= Isa::best()
    }

    /// `self`, or the best supported instruction set below it: what kernels asked to run on
    /// `self` run on.
    pub fn supported(self) -> Isa {
        self.min(Isa::best())
    }

    /// The name benchmarks print: `baseline`, `avx2` or `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }
}

impl Default for Isa {
    /// [`Isa::best`].
    fn default() -> Self {
        Isa::best()
    }
}

impl std::fmt::Display for Isa {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The best instruction set the CPU has (a CPUID query; [`Isa::best`] caches it).
fn detected() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

/// Runs `k` compiled for `isa`, or for the best instruction set the CPU has below it
/// ([`Isa::supported`]). Same bits either way (module docs).
#[allow(unsafe_code)]
pub fn run_on<K: Kernel>(isa: Isa, k: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        // `std`'s feature detection (cached by `std`), not `Isa::best`, so that the promise
        // below rests on nothing but the CPU.
        let isa = isa.min(detected());
        if isa == Isa::Avx512 {
            // SAFETY: `x86::avx512` only requires AVX-512F, which the CPU has (`detected`).
            return unsafe { x86::avx512(k) };
        }
        if isa == Isa::Avx2 {
            // SAFETY: `x86::avx2` only requires AVX2, which the CPU has (`detected`).
            return unsafe { x86::avx2(k) };
        }
    }
    let _ = isa;
    k.run::<2>()
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Kernel;

    #[target_feature(enable = "avx512f")]
    pub(super) fn avx512<K: Kernel>(k: K) -> K::Output {
        k.run::<8>()
    }

    #[target_feature(enable = "avx2")]
    pub(super) fn avx2<K: Kernel>(k: K) -> K::Output {
        k.run::<4>()
    }
}

/// The lanes' total, in a fixed pairwise order.
#[inline(always)]
pub fn lane_sum(a: &Lanes) -> f64 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

/// `ln 2` split so that `k · LN2_HI` is exact for `|k| < 2¹¹` (fdlibm's constants, digits
/// as published; they parse to the same `f64` as the shortest form).
#[allow(clippy::excessive_precision)]
const LN2_HI: f64 = 6.931_471_803_691_238_164_90e-1;
#[allow(clippy::excessive_precision)]
const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;
/// `1.5 · 2⁵²`: adding it rounds a value of magnitude < 2⁵¹ to an integer, which then sits
/// in the low mantissa bits.
const SHIFTER: f64 = 6_755_399_441_055_744.0;

/// `2ᵏ` for `t = k + SHIFTER`, `k + 1023` in `[1, 2046]`: the low 12 bits of the mantissa
/// of `t + 1023` are `k + 1023` (2⁵¹ contributes nothing to them), shifted into the exponent.
#[inline(always)]
fn pow2_of_shifted(t: f64) -> f64 {
    f64::from_bits(t.to_bits().wrapping_add(1023) << 52)
}

/// `eˣ` in every lane, within 1 ulp of the correctly rounded value: a subnormal below
/// −708.4, 0 below −745.2, ∞ above 709.8, NaN for NaN (tested against `f64::exp`).
///
/// `x = k ln 2 + r`, `|r| ≤ ln 2 / 2`; `eʳ` by SLEEF's degree-11 polynomial (`xexp`); `2ᵏ`
/// applied as `2^h · 2^(k − h)`, `h = k/2` rounded, so that both factors are normal numbers
/// and a subnormal result is rounded once. Lane by lane, `W` lanes: callers pass one
/// register's worth.
#[inline(always)]
#[allow(clippy::excessive_precision)] // SLEEF's coefficients, digits as published.
pub fn exp_lanes<const W: usize>(x: &[f64; W]) -> [f64; W] {
    let mut out = [0.0; W];
    for l in 0..W {
        // Clamped to where the result is 0 or ∞ anyway, so that `k` below stays in the
        // range the two-factor scaling handles (NaN passes through both tests).
        let x = if x[l] > 710.0 { 710.0 } else { x[l] };
        let x = if x < -746.0 { -746.0 } else { x };
        let t = x * std::f64::consts::LOG2_E + SHIFTER;
        let k = t - SHIFTER;
        let s = (x - k * LN2_HI) - k * LN2_LO;
        let mut u = 2.088_606_211_072_836_875_363_41e-9;
        u = u * s + 2.511_129_308_928_765_186_106_61e-8;
        u = u * s + 2.755_739_112_349_004_718_933_38e-7;
        u = u * s + 2.755_723_629_119_288_276_294_23e-6;
        u = u * s + 2.480_158_715_923_547_299_879_1e-5;
        u = u * s + 1.984_126_989_605_092_055_649_75e-4;
        u = u * s + 1.388_888_888_897_744_922_079_62e-3;
        u = u * s + 8.333_333_333_316_527_216_649_84e-3;
        u = u * s + 4.166_666_666_666_650_475_914_22e-2;
        u = u * s + 1.666_666_666_666_668_517_038_37e-1;
        u = u * s + 0.5;
        let e = 1.0 + ((s * s) * u + s);
        // k = h + (k − h), h = round(k/2): both halves stay in the normal range.
        let th = k * 0.5 + SHIFTER;
        let h = th - SHIFTER;
        let tr = (k - h) + SHIFTER;
        out[l] = (e * pow2_of_shifted(th)) * pow2_of_shifted(tr);
    }
    out
}

/// `rows` (row-major, `n · D`) as blocks of [`LANES`] particles, the last padded with zeros.
pub fn to_blocks<const D: usize>(rows: &[f64], blocks: &mut Vec<f64>) {
    let n = rows.len() / D;
    blocks.clear();
    blocks.resize(n.div_ceil(LANES) * D * LANES, 0.0);
    for (p, theta) in rows.chunks_exact(D).enumerate() {
        let block = &mut blocks[(p / LANES) * D * LANES..(p / LANES + 1) * D * LANES];
        for (j, t) in theta.iter().enumerate() {
            block[j * LANES + p % LANES] = *t;
        }
    }
}

/// A flat block buffer ([`to_blocks`]) as blocks.
#[inline(always)]
fn as_blocks<const D: usize>(flat: &[f64]) -> &[[Lanes; D]] {
    flat.as_chunks::<LANES>().0.as_chunks::<D>().0
}

/// `v` (at most [`LANES`] values) padded with `fill`.
#[inline(always)]
fn pad(v: &[f64], fill: f64) -> Lanes {
    let mut out = [fill; LANES];
    out[..v.len()].copy_from_slice(v);
    out
}

/// What one measurement says about `c = φᵀθ`, with the branches taken once per pass.
#[derive(Clone, Copy)]
enum Likelihood {
    /// A detection, Gaussian noise only: `k (y − c)²`.
    Gaussian { y: f64, k: f64 },
    /// A detection by a sensor that can miss: `k (y − c)² + ln P_D(c)`.
    GaussianDetected { y: f64, k: f64 },
    /// A miss: `ln(1 − P_D(c))`.
    Missed,
}

/// Log-likelihoods of one block (per particle the sequential code's arithmetic: `φᵀθ` summed
/// in term order from 0, then `k·r·r`).
#[inline(always)]
fn log_likelihoods<const D: usize>(
    phi: &[f64; D],
    kind: Likelihood,
    sensor: &SensorModel,
    block: &[Lanes; D],
) -> Lanes {
    let mut c = [0.0; LANES];
    for j in 0..D {
        let j = opaque::<D>(j);
        for l in 0..LANES {
            c[l] += phi[j] * block[j][l];
        }
    }
    let mut ll = [0.0; LANES];
    match kind {
        Likelihood::Gaussian { y, k } => {
            for l in 0..LANES {
                let r = y - c[l];
                ll[l] = k * r * r;
            }
        }
        Likelihood::GaussianDetected { y, k } => {
            // ln P_D(c): a scalar exp and ln per particle, only for sensors that miss.
            for l in 0..LANES {
                let r = y - c[l];
                ll[l] = k * r * r + sensor.detection.probability(c[l]).max(1e-300).ln();
            }
        }
        Likelihood::Missed => {
            for l in 0..LANES {
                ll[l] = sensor.log_likelihood(Outcome::Missed, c[l]);
            }
        }
    }
    ll
}

/// `e^(x − shift)` of one chunk (0 below e⁻⁷⁴⁵, where `exp` underflows anyway), the
/// exponentials `W` lanes at a time (one register: the polynomial's temporaries then fit in
/// the register file).
#[inline(always)]
fn exp_shifted<const W: usize>(x: &Lanes, shift: f64) -> Lanes {
    let mut d = [0.0; LANES];
    for l in 0..LANES {
        d[l] = x[l] - shift;
    }
    let mut e = [0.0; LANES];
    for (x, out) in d.as_chunks::<W>().0.iter().zip(e.as_chunks_mut::<W>().0) {
        *out = exp_lanes::<W>(x);
    }
    for l in 0..LANES {
        e[l] = if d[l] > -745.0 { e[l] } else { 0.0 };
    }
    e
}

/// The measurement update in one pass over the particles: adds the log-likelihood of one
/// measurement at features `phi` to every log weight and log target, sets the weights to
/// `e^(lw − shift)` and sums their moments ([`MomentSums`], shifted by `k`; the moments of
/// unnormalised weights are those of the normalised ones). Returns the sums (`Σw` among
/// them). [`Rescale`] then normalises the weights.
///
/// The shift has to be chosen before the pass: the filter passes 0, an upper bound of every
/// log weight after the update (normalised log weights are ≤ 0 and a log-likelihood is
/// ≤ 0), and redoes the weights with the largest log weight as the shift ([`ExpSum`],
/// [`NormaliseMoments`]) in the rare update where that bound is too loose (`Σw` tiny: the
/// weights lose precision or underflow) or does not hold (`Σw` infinite).
pub struct Update<'a, const D: usize> {
    /// The particles as blocks ([`to_blocks`]).
    pub blocks: &'a [f64],
    /// `n` log weights, updated.
    pub log_weights: &'a mut [f64],
    /// `n` log targets, updated by the same amount.
    pub log_targets: &'a mut [f64],
    /// `n` weights, written: `e^(lw − shift)`, not normalised.
    pub weights: &'a mut [f64],
    /// `φ` of the measurement.
    pub phi: [f64; D],
    /// What was measured.
    pub outcome: Outcome,
    /// The sensor model.
    pub sensor: SensorModel,
    /// The weights' shift.
    pub shift: f64,
    /// The moments' shift (a point inside the cloud: the filter passes its previous mean).
    pub k: [f64; D],
}

impl<const D: usize> Update<'_, D> {
    /// The pass for one kind of likelihood (a separate loop each, so that the branch is not
    /// taken per particle).
    #[inline(always)]
    fn pass<const W: usize>(self, kind: Likelihood) -> MomentSums<D> {
        let blocks = as_blocks::<D>(self.blocks);
        let mut sums = MomentSums::new(self.k);
        let (lw_chunks, lw_tail) = self.log_weights.as_chunks_mut::<LANES>();
        let (lt_chunks, lt_tail) = self.log_targets.as_chunks_mut::<LANES>();
        let (w_chunks, w_tail) = self.weights.as_chunks_mut::<LANES>();
        let full = w_chunks.len();
        for (block, ((lw, lt), w)) in blocks
            .iter()
            .zip(lw_chunks.iter_mut().zip(lt_chunks).zip(w_chunks))
        {
            let ll = log_likelihoods(&self.phi, kind, &self.sensor, block);
            // Through locals: the compiler cannot tell that the three arrays do not overlap,
            // and would otherwise keep every load after every store, lane by lane.
            let (mut nlw, mut nlt) = (*lw, *lt);
            for l in 0..LANES {
                nlw[l] += ll[l];
                nlt[l] += ll[l];
            }
            let nw = exp_shifted::<W>(&nlw, self.shift);
            *lw = nlw;
            *lt = nlt;
            *w = nw;
            sums.add(block, &nw);
        }
        if let Some(block) = blocks.get(full).filter(|_| !w_tail.is_empty()) {
            let ll = log_likelihoods(&self.phi, kind, &self.sensor, block);
            let mut nlw = [f64::NEG_INFINITY; LANES];
            for (l, (lw, lt)) in lw_tail.iter_mut().zip(lt_tail).enumerate() {
                *lw += ll[l];
                *lt += ll[l];
                nlw[l] = *lw;
            }
            // Padding lanes: e^(−∞) = 0, weight 0.
            let nw = exp_shifted::<W>(&nlw, self.shift);
            let k = w_tail.len();
            w_tail.copy_from_slice(&nw[..k]);
            sums.add(block, &nw);
        }
        sums
    }
}

impl<const D: usize> Kernel for Update<'_, D> {
    type Output = MomentSums<D>;

    #[inline(always)]
    fn run<const W: usize>(self) -> Self::Output {
        let k = -0.5 / self.sensor.noise_variance;
        let kind = match self.outcome {
            Outcome::Detected { confidence: y } if self.sensor.detection.can_miss() => {
                Likelihood::GaussianDetected { y, k }
            }
            Outcome::Detected { confidence: y } => Likelihood::Gaussian { y, k },
            Outcome::Missed => Likelihood::Missed,
        };
        // One monomorphic loop per kind.
        match kind {
            Likelihood::Gaussian { .. } => self.pass::<W>(kind),
            Likelihood::GaussianDetected { .. } => self.pass::<W>(kind),
            Likelihood::Missed => self.pass::<W>(kind),
        }
    }
}

/// `lw −= shift`, `w *= scale`: the normalisation after [`Update`]; returns `Σw²` of the
/// scaled weights (the same sum, in the same lanes, as [`SumSquares`] of them).
pub struct Rescale<'a> {
    /// `n` log weights.
    pub log_weights: &'a mut [f64],
    /// `n` weights.
    pub weights: &'a mut [f64],
    /// Subtracted from every log weight.
    pub shift: f64,
    /// Multiplies every weight.
    pub scale: f64,
}

impl Kernel for Rescale<'_> {
    type Output = f64;

    #[inline(always)]
    fn run<const W: usize>(self) -> f64 {
        for lw in self.log_weights.iter_mut() {
            *lw -= self.shift;
        }
        let mut s = [0.0; LANES];
        let (chunks, tail) = self.weights.as_chunks_mut::<LANES>();
        for w in chunks {
            let mut v = *w;
            for l in 0..LANES {
                v[l] *= self.scale;
                s[l] += v[l] * v[l];
            }
            *w = v;
        }
        for (l, w) in tail.iter_mut().enumerate() {
            *w *= self.scale;
            s[l] += *w * *w;
        }
        lane_sum(&s)
    }
}

/// `w = e^(lw − max)` (0 below e⁻⁷⁴⁵); returns `Σw`.
pub struct ExpSum<'a> {
    /// `n` log weights.
    pub log_weights: &'a [f64],
    /// `n` unnormalised weights, written.
    pub weights: &'a mut [f64],
    /// The largest log weight.
    pub max: f64,
}

impl Kernel for ExpSum<'_> {
    type Output = f64;

    #[inline(always)]
    fn run<const W: usize>(self) -> f64 {
        let mut sum = [0.0; LANES];
        let (lw_chunks, lw_tail) = self.log_weights.as_chunks::<LANES>();
        let (w_chunks, w_tail) = self.weights.as_chunks_mut::<LANES>();
        for (lw, w) in lw_chunks.iter().zip(w_chunks) {
            let e = exp_shifted::<W>(lw, self.max);
            for l in 0..LANES {
                sum[l] += e[l];
            }
            *w = e;
        }
        if !lw_tail.is_empty() {
            let e = exp_shifted::<W>(&pad(lw_tail, f64::NEG_INFINITY), self.max);
            for l in 0..LANES {
                sum[l] += e[l];
            }
            let k = w_tail.len();
            w_tail.copy_from_slice(&e[..k]);
        }
        lane_sum(&sum)
    }
}

/// The largest dimension whose loops over the components the compiler unrolls.
const SMALL: usize = 8;

/// `j`, hidden from the optimiser when `D` is large. Why: a loop over the components whose
/// body works on the [`LANES`] lanes of a block should become one register operation per
/// component; when the loop is too long to unroll (`D = 20`), the compiler instead vectorises
/// it across the components, with gathers and scatters (every component of a block is a
/// stride of [`LANES`] values away), which is several times slower. An index it cannot see
/// through stops that, and costs a register move.
#[inline(always)]
fn opaque<const D: usize>(j: usize) -> usize {
    if D <= SMALL {
        j
    } else {
        std::hint::black_box(j)
    }
}

/// Lane partial sums of the weighted moments, shifted by a particle `k` of the cloud:
/// `Σw`, `Σw²`, `Σw(θ−k)` and the upper triangle of `Σw(θ−k)(θ−k)ᵀ`. With `k` inside the
/// cloud, `|mean − k|` is of the order of the spread and `cov = S/Σw − (m−k)(m−k)ᵀ` loses no
/// significant digits.
pub struct MomentSums<const D: usize> {
    k: [f64; D],
    total: Lanes,
    squares: Lanes,
    first: [Lanes; D],
    second: [[Lanes; D]; D],
}

/// Where [`MomentSums::finish`] writes the mean and the covariance (row-major).
pub struct Moments<'a> {
    /// `D` values, written.
    pub mean: &'a mut [f64],
    /// `D × D` values, written.
    pub cov: &'a mut [f64],
}

impl<const D: usize> MomentSums<D> {
    /// Empty sums, shifted by `k`.
    #[inline(always)]
    pub fn new(k: [f64; D]) -> Self {
        MomentSums {
            k,
            total: [0.0; LANES],
            squares: [0.0; LANES],
            first: [[0.0; LANES]; D],
            second: [[[0.0; LANES]; D]; D],
        }
    }

    /// Adds one block with its weights (padding lanes weigh 0 and add nothing: `0·(θ−k)` is
    /// ±0 for finite values, and `s + (±0) = s` for sums that are never −0).
    ///
    /// The lanes of one sum are one AVX-512 register. All 29 sums (at `D = 6`) stay in
    /// registers with AVX-512 (32 registers); with AVX2 and SSE2 the compiler keeps some in
    /// memory, which costs loads and stores but no arithmetic. (Splitting the sums into
    /// groups over tiles of blocks was tried: the loop overhead cost more than the spills
    /// saved.)
    #[inline(always)]
    pub fn add(&mut self, block: &[Lanes; D], w: &Lanes) {
        for l in 0..LANES {
            self.total[l] += w[l];
            self.squares[l] += w[l] * w[l];
        }
        let mut d = [[0.0; LANES]; D];
        for j in 0..D {
            let j = opaque::<D>(j);
            for l in 0..LANES {
                d[j][l] = block[j][l] - self.k[j];
            }
        }
        for i in 0..D {
            let mut wd = [0.0; LANES];
            for l in 0..LANES {
                wd[l] = w[l] * d[i][l];
                self.first[i][l] += wd[l];
            }
            for j in i..D {
                let j = opaque::<D>(j);
                for l in 0..LANES {
                    self.second[i][j][l] += wd[l] * d[j][l];
                }
            }
        }
    }

    /// `Σw`.
    pub fn total(&self) -> f64 {
        lane_sum(&self.total)
    }

    /// Mean and covariance into `out`, normalised by `Σw` (so unnormalised weights give the
    /// moments of the normalised ones); returns the ESS `1/Σw²`, meaningful when the weights
    /// were normalised.
    pub fn finish(&self, out: Moments<'_>) -> f64 {
        let total = lane_sum(&self.total);
        let inv = if total > 0.0 { 1.0 / total } else { 0.0 };
        let mut m = [0.0; D];
        for j in 0..D {
            m[j] = lane_sum(&self.first[j]) * inv;
            out.mean[j] = self.k[j] + m[j];
        }
        for i in 0..D {
            for j in i..D {
                let v = lane_sum(&self.second[i][j]) * inv - m[i] * m[j];
                out.cov[i * D + j] = v;
                out.cov[j * D + i] = v;
            }
        }
        let s = lane_sum(&self.squares);
        if s > 0.0 { 1.0 / s } else { 0.0 }
    }
}

/// The first particle with a positive weight (the first particle if none has): the
/// moments' shift where no better point is known, as the sequential code chose it.
#[inline(always)]
fn first_positive(weights: &[f64]) -> usize {
    weights.iter().position(|w| *w > 0.0).unwrap_or(0)
}

/// Particle `p` of a block buffer (zeros past the end).
#[inline(always)]
fn block_particle<const D: usize>(blocks: &[[Lanes; D]], p: usize) -> [f64; D] {
    match blocks.get(p / LANES) {
        Some(b) => std::array::from_fn(|j| b[j][p % LANES]),
        None => [0.0; D],
    }
}

/// Weighted moments of block-stored particles (`n` = `weights.len()`), shifted by the first
/// particle with positive weight; returns the ESS.
pub struct BlockMoments<'a, const D: usize> {
    /// The particles as blocks ([`to_blocks`]).
    pub blocks: &'a [f64],
    /// `n` weights.
    pub weights: &'a [f64],
    /// Where the moments go.
    pub out: Moments<'a>,
}

impl<const D: usize> Kernel for BlockMoments<'_, D> {
    type Output = f64;

    #[inline(always)]
    fn run<const W: usize>(self) -> f64 {
        let blocks = as_blocks::<D>(self.blocks);
        let k = block_particle(blocks, first_positive(self.weights));
        let mut sums = MomentSums::<D>::new(k);
        let (w_chunks, w_tail) = self.weights.as_chunks::<LANES>();
        for (block, w) in blocks.iter().zip(w_chunks) {
            sums.add(block, w);
        }
        if let Some(block) = blocks.get(w_chunks.len()).filter(|_| !w_tail.is_empty()) {
            sums.add(block, &pad(w_tail, 0.0));
        }
        sums.finish(self.out)
    }
}

/// Weighted moments of row-major particles (`rows`, `n · D`): the same sums in the same
/// lanes, with the same shift, as [`BlockMoments`], so both layouts give the same bits;
/// returns the ESS.
pub struct RowMoments<'a, const D: usize> {
    /// The particles, particle after particle.
    pub rows: &'a [f64],
    /// `n` weights.
    pub weights: &'a [f64],
    /// Where the moments go.
    pub out: Moments<'a>,
}

impl<const D: usize> Kernel for RowMoments<'_, D> {
    type Output = f64;

    #[inline(always)]
    fn run<const W: usize>(self) -> f64 {
        // As the sequential code did, extra values on either side are ignored.
        let n = self.weights.len().min(self.rows.len() / D);
        let (rows, weights) = (&self.rows[..n * D], &self.weights[..n]);
        let (row_chunks, _) = rows.as_chunks::<D>();
        let k = row_chunks
            .get(first_positive(weights))
            .copied()
            .unwrap_or([0.0; D]);
        let mut sums = MomentSums::<D>::new(k);
        let (w_chunks, w_tail) = weights.as_chunks::<LANES>();
        let (groups, rest) = row_chunks.as_chunks::<LANES>();
        for (group, w) in groups.iter().zip(w_chunks) {
            // Transposed into one block (in registers or on the stack).
            let block: [Lanes; D] = std::array::from_fn(|j| std::array::from_fn(|l| group[l][j]));
            sums.add(&block, w);
        }
        if !w_tail.is_empty() {
            let mut block = [[0.0; LANES]; D];
            for (l, row) in rest.iter().enumerate() {
                for j in 0..D {
                    block[j][l] = row[j];
                }
            }
            sums.add(&block, &pad(w_tail, 0.0));
        }
        sums.finish(self.out)
    }
}

/// Normalisation and moments in one pass: `lw −= shift`, `w *= inv`, then the moments of
/// the normalised weights shifted by `k`; returns the ESS (`Σw²` in the lanes of
/// [`SumSquares`]). The filter's fallback after an [`Update`] whose shift did not fit.
pub struct NormaliseMoments<'a, const D: usize> {
    /// The particles as blocks ([`to_blocks`]).
    pub blocks: &'a [f64],
    /// `n` log weights, shifted.
    pub log_weights: &'a mut [f64],
    /// `n` weights, scaled by `inv`.
    pub weights: &'a mut [f64],
    /// `max + ln Σw`.
    pub shift: f64,
    /// `1 / Σw`.
    pub inv: f64,
    /// The moments' shift.
    pub k: [f64; D],
    /// Where the moments go.
    pub out: Moments<'a>,
}

impl<const D: usize> Kernel for NormaliseMoments<'_, D> {
    type Output = f64;

    #[inline(always)]
    fn run<const W: usize>(self) -> f64 {
        let blocks = as_blocks::<D>(self.blocks);
        let mut sums = MomentSums::<D>::new(self.k);
        let (lw_chunks, lw_tail) = self.log_weights.as_chunks_mut::<LANES>();
        let (w_chunks, w_tail) = self.weights.as_chunks_mut::<LANES>();
        let full = w_chunks.len();
        for (block, (lw, w)) in blocks.iter().zip(lw_chunks.iter_mut().zip(w_chunks)) {
            // Through locals, as in `Update`.
            let (mut nlw, mut nw) = (*lw, *w);
            for l in 0..LANES {
                nlw[l] -= self.shift;
                nw[l] *= self.inv;
            }
            *lw = nlw;
            *w = nw;
            sums.add(block, &nw);
        }
        if let Some(block) = blocks.get(full).filter(|_| !w_tail.is_empty()) {
            for (lw, w) in lw_tail.iter_mut().zip(w_tail.iter_mut()) {
                *lw -= self.shift;
                *w *= self.inv;
            }
            sums.add(block, &pad(w_tail, 0.0));
        }
        sums.finish(self.out)
    }
}

/// Particles `8g .. 8g + 8` of row-major `rows` as one block (in registers or on the stack).
#[inline(always)]
fn transpose<const D: usize>(group: &[[f64; D]; LANES]) -> [Lanes; D] {
    std::array::from_fn(|j| std::array::from_fn(|l| group[l][j]))
}

/// The predictions of the five candidate viewpoints, `cⁱⱼ = φⱼᵀθⁱ`, of row-major particles:
/// the planners' `predict_all`. Per particle the sequential arithmetic (`φⱼᵀθ` summed in term
/// order from 0), so the same bits as a particle-by-particle loop, eight particles at a time.
pub struct Predict5<'a, const D: usize> {
    /// The particles, particle after particle (`n · D`).
    pub rows: &'a [f64],
    /// The five feature vectors.
    pub phis: [[f64; D]; 5],
    /// Candidate-major output, `out[j·n + i]`: `5 · n` values, written (extra values are left
    /// alone).
    pub out: &'a mut [f64],
}

impl<const D: usize> Kernel for Predict5<'_, D> {
    type Output = ();

    #[inline(always)]
    fn run<const W: usize>(self) {
        let n = (self.rows.len() / D).min(self.out.len() / 5);
        let (rows, _) = self.rows[..n * D].as_chunks::<D>();
        let (o0, rest) = self.out.split_at_mut(n);
        let (o1, rest) = rest.split_at_mut(n);
        let (o2, rest) = rest.split_at_mut(n);
        let (o3, rest) = rest.split_at_mut(n);
        let o4 = &mut rest[..n];
        let mut outs: [&mut [f64]; 5] = [o0, o1, o2, o3, o4];
        let (groups, tail) = rows.as_chunks::<LANES>();
        for (g, group) in groups.iter().enumerate() {
            let block = transpose(group);
            let mut c = [[0.0; LANES]; 5];
            for k in 0..D {
                let k = opaque::<D>(k);
                for j in 0..5 {
                    for l in 0..LANES {
                        c[j][l] += self.phis[j][k] * block[k][l];
                    }
                }
            }
            for (o, c) in outs.iter_mut().zip(&c) {
                o[g * LANES..(g + 1) * LANES].copy_from_slice(c);
            }
        }
        let done = groups.len() * LANES;
        for (i, theta) in tail.iter().enumerate() {
            for (o, phi) in outs.iter_mut().zip(&self.phis) {
                let mut c = 0.0;
                for k in 0..D {
                    c += phi[k] * theta[k];
                }
                o[done + i] = c;
            }
        }
    }
}

/// The predictive mean and variance of `c = φᵀθ` over row-major particles with normalised
/// weights: `C̄ = Σwc`, then `P = Σw(c − C̄)²` (two passes, so a large mean does not cancel
/// the spread), each sum in [`LANES`] partial sums; `c` per particle as [`Predict5`] has it.
pub struct RowPredictive<'a, const D: usize> {
    /// The particles, particle after particle.
    pub rows: &'a [f64],
    /// `n` weights (extra values on either side are ignored).
    pub weights: &'a [f64],
    /// The features.
    pub phi: [f64; D],
}

impl<const D: usize> RowPredictive<'_, D> {
    /// `φᵀθ` of one block.
    #[inline(always)]
    fn block(&self, block: &[Lanes; D]) -> Lanes {
        let mut c = [0.0; LANES];
        for k in 0..D {
            let k = opaque::<D>(k);
            for l in 0..LANES {
                c[l] += self.phi[k] * block[k][l];
            }
        }
        c
    }

    /// `Σ w·f(c)` over the particles, in lanes (padding lanes weigh 0).
    #[inline(always)]
    fn sum(&self, f: impl Fn(f64) -> f64) -> f64 {
        let n = self.weights.len().min(self.rows.len() / D);
        let (rows, _) = self.rows[..n * D].as_chunks::<D>();
        let (groups, rest) = rows.as_chunks::<LANES>();
        let (w_chunks, w_tail) = self.weights[..n].as_chunks::<LANES>();
        let mut s = [0.0; LANES];
        for (group, w) in groups.iter().zip(w_chunks) {
            let c = self.block(&transpose(group));
            for l in 0..LANES {
                s[l] += w[l] * f(c[l]);
            }
        }
        if !w_tail.is_empty() {
            let mut block = [[0.0; LANES]; D];
            for (l, row) in rest.iter().enumerate() {
                for j in 0..D {
                    block[j][l] = row[j];
                }
            }
            let c = self.block(&block);
            let w = pad(w_tail, 0.0);
            for l in 0..LANES {
                s[l] += w[l] * f(c[l]);
            }
        }
        lane_sum(&s)
    }
}

impl<const D: usize> Kernel for RowPredictive<'_, D> {
    /// `(C̄, P)`.
    type Output = (f64, f64);

    #[inline(always)]
    fn run<const W: usize>(self) -> (f64, f64) {
        let mean = self.sum(|c| c);
        let var = self.sum(|c| {
            let d = c - mean;
            d * d
        });
        (mean, var)
    }
}

/// `Σw²` in lanes.
pub struct SumSquares<'a> {
    /// The weights.
    pub weights: &'a [f64],
}

impl Kernel for SumSquares<'_> {
    type Output = f64;

    #[inline(always)]
    fn run<const W: usize>(self) -> f64 {
        let mut s = [0.0; LANES];
        let (chunks, tail) = self.weights.as_chunks::<LANES>();
        for w in chunks {
            for l in 0..LANES {
                s[l] += w[l] * w[l];
            }
        }
        let w = pad(tail, 0.0);
        for l in 0..LANES {
            s[l] += w[l] * w[l];
        }
        lane_sum(&s)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::sensor::DetectionModel;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    /// Distance in units in the last place (for finite values of one sign).
    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    fn exp1(x: f64) -> f64 {
        exp_lanes::<1>(&[x])[0]
    }

    #[test]
    fn exp_is_within_one_ulp_of_the_library_exp() {
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut worst = 0;
        for i in 0..400_000 {
            // Dense near 0 (where the filter's weights live), and over the whole range.
            let x = match i % 3 {
                0 => rng.random_range(-40.0..1.0),
                1 => rng.random_range(-745.0..709.0),
                _ => rng.random_range(-1e-6..1e-6),
            };
            let (a, b) = (exp1(x), x.exp());
            worst = worst.max(ulps(a, b));
            assert!(ulps(a, b) <= 1, "exp({x:e}) = {a:e}, library {b:e}");
        }
        assert!(worst <= 1);
        for x in [
            0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 709.0, -708.0, -708.39, -740.0, -745.0,
        ] {
            assert!(ulps(exp1(x), x.exp()) <= 1, "{x}");
        }
        assert_eq!(exp1(0.0), 1.0);
        assert_eq!(exp1(709.8), f64::INFINITY);
        assert_eq!(exp1(1e300), f64::INFINITY);
        assert_eq!(exp1(-745.2), 0.0);
        assert_eq!(exp1(-1e300), 0.0);
        assert_eq!(exp1(f64::NEG_INFINITY), 0.0);
        assert!(exp1(f64::NAN).is_nan());
    }

    proptest! {
        #[test]
        fn exp_matches_the_library_in_every_lane(xs in prop::array::uniform8(-745.0f64..709.0)) {
            let e = exp_lanes::<8>(&xs);
            for (x, e) in xs.iter().zip(e) {
                prop_assert!(ulps(e, x.exp()) <= 1, "exp({}) = {}", x, e);
            }
        }
    }

    /// Particles, row-major, with weights (some zero) that sum to 1.
    fn cloud(n: usize, dim: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let rows: Vec<f64> = (0..n * dim).map(|_| rng.random_range(-3.0..3.0)).collect();
        let mut w: Vec<f64> = (0..n)
            .map(|i| if i % 7 == 3 { 0.0 } else { rng.random::<f64>() })
            .collect();
        let s: f64 = w.iter().sum();
        w.iter_mut().for_each(|v| *v /= s);
        (rows, w)
    }

    fn blocks<const D: usize>(rows: &[f64]) -> Vec<f64> {
        let mut b = Vec::new();
        to_blocks::<D>(rows, &mut b);
        b
    }

    fn row_moments<const D: usize>(isa: Isa, rows: &[f64], w: &[f64]) -> (Vec<f64>, Vec<f64>, f64) {
        let (mut m, mut c) = (vec![0.0; D], vec![0.0; D * D]);
        let ess = run_on(
            isa,
            RowMoments::<D> {
                rows,
                weights: w,
                out: Moments {
                    mean: &mut m,
                    cov: &mut c,
                },
            },
        );
        (m, c, ess)
    }

    fn block_moments<const D: usize>(isa: Isa, b: &[f64], w: &[f64]) -> (Vec<f64>, Vec<f64>, f64) {
        let (mut m, mut c) = (vec![0.0; D], vec![0.0; D * D]);
        let ess = run_on(
            isa,
            BlockMoments::<D> {
                blocks: b,
                weights: w,
                out: Moments {
                    mean: &mut m,
                    cov: &mut c,
                },
            },
        );
        (m, c, ess)
    }

    /// The sequential two-pass moments the kernels replace.
    fn reference(dim: usize, rows: &[f64], w: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let mut m = vec![0.0; dim];
        for (t, w) in rows.chunks_exact(dim).zip(w) {
            for j in 0..dim {
                m[j] += w * t[j];
            }
        }
        let mut c = vec![0.0; dim * dim];
        for (t, w) in rows.chunks_exact(dim).zip(w) {
            for i in 0..dim {
                for j in 0..dim {
                    c[i * dim + j] += w * (t[i] - m[i]) * (t[j] - m[j]);
                }
            }
        }
        (m, c)
    }

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    fn check_moments<const D: usize>(n: usize, seed: u64) {
        let (rows, w) = cloud(n, D, seed);
        let b = blocks::<D>(&rows);
        let first = block_moments::<D>(Isa::Baseline, &b, &w);
        for isa in Isa::ALL {
            // Every instruction set, and both layouts, give the same bits.
            for got in [
                block_moments::<D>(isa, &b, &w),
                row_moments::<D>(isa, &rows, &w),
            ] {
                assert!(same_bits(&got.0, &first.0), "{isa:?} n {n}: mean");
                assert!(same_bits(&got.1, &first.1), "{isa:?} n {n}: cov");
                assert_eq!(got.2.to_bits(), first.2.to_bits(), "{isa:?} n {n}: ess");
            }
        }
        let (m, c) = reference(D, &rows, &w);
        for j in 0..D {
            assert!((first.0[j] - m[j]).abs() < 1e-13, "mean {j}");
        }
        for k in 0..D * D {
            assert!(
                (first.1[k] - c[k]).abs() < 1e-12,
                "cov {k}: {} vs {}",
                first.1[k],
                c[k]
            );
        }
        let ess = 1.0 / w.iter().map(|v| v * v).sum::<f64>();
        assert!((first.2 - ess).abs() < 1e-9 * ess);
        assert_eq!(first.2.to_bits(), {
            let s = run_on(Isa::Avx512, SumSquares { weights: &w });
            (1.0 / s).to_bits()
        });
    }

    #[test]
    fn moments_agree_across_instruction_sets_layouts_and_tails() {
        for n in [1, 2, 7, 8, 9, 15, 16, 17, 63, 64, 65, 1000, 1003] {
            check_moments::<6>(n, n as u64);
            check_moments::<20>(n, n as u64);
        }
        // No weight at all: zero moments, no NaN.
        let (rows, _) = cloud(10, 6, 1);
        let (m, c, ess) = row_moments::<6>(Isa::Avx512, &rows, &[0.0; 10]);
        assert!(m.iter().chain(&c).all(|v| v.is_finite()));
        assert_eq!(ess, 0.0);
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]
        #[test]
        fn moments_are_the_same_bits_everywhere_and_match_the_reference(
            n in 1usize..300,
            seed in 0u64..1000,
        ) {
            check_moments::<6>(n, seed);
        }

        #[test]
        fn the_shift_free_update_normalises_as_the_shifted_one(
            n in 1usize..200,
            seed in 0u64..1000,
            y in -2.0f64..3.0,
        ) {
            // The filter's fast path (weights e^lw, shift 0, moments of the unnormalised
            // weights) and its fallback (shifted by the maximum, moments of the normalised
            // weights) give the same weights and moments up to rounding.
            let (rows, w0) = cloud(n, 6, seed);
            let b = blocks::<6>(&rows);
            let lw0: Vec<f64> = w0.iter().map(|w| w.max(1e-300).ln()).collect();
            let sensor = SensorModel { noise_variance: 0.5, detection: DetectionModel::ALWAYS };
            let (mut lw, mut lt, mut w) = (lw0.clone(), lw0.clone(), vec![0.0; n]);
            let k = [0.2; 6];
            let sums = run_on(Isa::best(), Update::<6> {
                blocks: &b,
                log_weights: &mut lw,
                log_targets: &mut lt,
                weights: &mut w,
                phi: [0.3, -0.2, 0.5, 0.1, 0.7, -0.4],
                outcome: Outcome::Detected { confidence: y },
                sensor,
                shift: 0.0,
                k,
            });
            let (mut lw2, mut w2) = (lw.clone(), w.clone());
            let (mut m, mut c) = (vec![0.0; 6], vec![0.0; 36]);
            let total = sums.total();
            sums.finish(Moments { mean: &mut m, cov: &mut c });
            let squares = run_on(Isa::best(), Rescale {
                log_weights: &mut lw,
                weights: &mut w,
                shift: total.ln(),
                scale: 1.0 / total,
            });
            let max = lw2.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
            let sum = run_on(Isa::best(), ExpSum { log_weights: &lw2, weights: &mut w2, max });
            let (mut m2, mut c2) = (vec![0.0; 6], vec![0.0; 36]);
            let ess = run_on(Isa::best(), NormaliseMoments::<6> {
                blocks: &b,
                log_weights: &mut lw2,
                weights: &mut w2,
                shift: max + sum.ln(),
                inv: 1.0 / sum,
                k,
                out: Moments { mean: &mut m2, cov: &mut c2 },
            });
            for (a, b) in w.iter().zip(&w2) {
                prop_assert!((a - b).abs() <= 1e-12 * b + 1e-300, "{} vs {}", a, b);
            }
            for (a, b) in lw.iter().zip(&lw2) {
                prop_assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{} vs {}", a, b);
            }
            for (a, b) in m.iter().chain(&c).zip(m2.iter().chain(&c2)) {
                prop_assert!((a - b).abs() <= 1e-12, "{} vs {}", a, b);
            }
            prop_assert!(((1.0 / squares) - ess).abs() <= 1e-9 * ess);
            let s: f64 = w.iter().sum();
            prop_assert!((s - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn the_update_kernels_agree_across_instruction_sets() {
        let models = [
            SensorModel {
                noise_variance: 0.5,
                detection: DetectionModel::ALWAYS,
            },
            SensorModel {
                noise_variance: 0.3,
                detection: DetectionModel {
                    max_probability: 0.9,
                    midpoint: 0.2,
                    width: 0.1,
                },
            },
        ];
        for n in [5, 8, 13, 640, 1001] {
            let (rows, w0) = cloud(n, 6, 7 + n as u64);
            let b = blocks::<6>(&rows);
            let lw0: Vec<f64> = w0.iter().map(|w| w.max(1e-300).ln()).collect();
            for sensor in models {
                for outcome in [
                    Outcome::Detected { confidence: 0.4 },
                    Outcome::Detected { confidence: 1e6 },
                    Outcome::Missed,
                ] {
                    let mut results = Vec::new();
                    for isa in Isa::ALL {
                        let (mut lw, mut lt, mut w) = (lw0.clone(), lw0.clone(), vec![0.0; n]);
                        let sums = run_on(
                            isa,
                            Update::<6> {
                                blocks: &b,
                                log_weights: &mut lw,
                                log_targets: &mut lt,
                                weights: &mut w,
                                phi: [0.3, -0.2, 0.5, 0.1, 0.7, -0.4],
                                outcome,
                                sensor,
                                shift: 0.0,
                                k: [0.1; 6],
                            },
                        );
                        let (mut m, mut c) = (vec![0.0; 6], vec![0.0; 36]);
                        sums.finish(Moments {
                            mean: &mut m,
                            cov: &mut c,
                        });
                        let (mut lw2, mut w2) = (lw.clone(), w.clone());
                        let max = lw.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
                        let sum = run_on(
                            isa,
                            ExpSum {
                                log_weights: &lw2,
                                weights: &mut w2,
                                max,
                            },
                        );
                        let (mut m2, mut c2) = (vec![0.0; 6], vec![0.0; 36]);
                        let ess = run_on(
                            isa,
                            NormaliseMoments::<6> {
                                blocks: &b,
                                log_weights: &mut lw2,
                                weights: &mut w2,
                                shift: max + sum.ln(),
                                inv: 1.0 / sum,
                                k: [0.1; 6],
                                out: Moments {
                                    mean: &mut m2,
                                    cov: &mut c2,
                                },
                            },
                        );
                        let squares = run_on(
                            isa,
                            Rescale {
                                log_weights: &mut lw,
                                weights: &mut w,
                                shift: 0.0,
                                scale: 0.5,
                            },
                        );
                        results.push((lw, lt, w, m, c, lw2, w2, m2, c2, ess, squares));
                    }
                    let r0 = &results[0];
                    for r in &results[1..] {
                        assert!(same_bits(&r.0, &r0.0) && same_bits(&r.1, &r0.1));
                        assert!(same_bits(&r.2, &r0.2) && same_bits(&r.3, &r0.3));
                        assert!(same_bits(&r.4, &r0.4) && same_bits(&r.5, &r0.5));
                        assert!(same_bits(&r.6, &r0.6) && same_bits(&r.7, &r0.7));
                        assert!(same_bits(&r.8, &r0.8));
                        assert_eq!(r.9.to_bits(), r0.9.to_bits());
                        assert_eq!(r.10.to_bits(), r0.10.to_bits());
                    }
                    // The fallback normalises.
                    let s: f64 = r0.6.iter().sum();
                    assert!((s - 1.0).abs() < 1e-12, "{s}");
                }
            }
        }
    }

    const PHIS: [[f64; 6]; 5] = [
        [0.3, -0.2, 0.5, 0.1, 0.7, -0.4],
        [1.0, 0.0, -1.0, 0.25, 0.5, 2.0],
        [-0.7, 0.3, 0.3, 0.9, -0.1, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        [2.5, -1.5, 0.125, 0.4, -0.6, 0.8],
    ];

    fn predict5(isa: Isa, rows: &[f64]) -> Vec<f64> {
        let mut out = vec![f64::NAN; 5 * (rows.len() / 6)];
        run_on(
            isa,
            Predict5::<6> {
                rows,
                phis: PHIS,
                out: &mut out,
            },
        );
        out
    }

    #[test]
    fn the_predictions_are_the_particle_by_particle_dot_products_bit_for_bit() {
        for n in [1, 7, 8, 9, 64, 1003] {
            let (rows, _) = cloud(n, 6, 40 + n as u64);
            let mut want = vec![0.0; 5 * n];
            for (i, theta) in rows.chunks_exact(6).enumerate() {
                for (j, phi) in PHIS.iter().enumerate() {
                    let mut c = 0.0;
                    for k in 0..6 {
                        c += phi[k] * theta[k];
                    }
                    want[j * n + i] = c;
                }
            }
            for isa in Isa::ALL {
                assert!(same_bits(&predict5(isa, &rows), &want), "{isa} n {n}");
            }
        }
    }

    fn row_predictive(isa: Isa, rows: &[f64], w: &[f64]) -> (f64, f64) {
        run_on(
            isa,
            RowPredictive::<6> {
                rows,
                weights: w,
                phi: PHIS[0],
            },
        )
    }

    #[test]
    fn the_predictive_moments_are_the_same_bits_on_every_instruction_set() {
        for n in [1, 7, 8, 9, 64, 1003] {
            let (rows, w) = cloud(n, 6, 70 + n as u64);
            let first = row_predictive(Isa::Baseline, &rows, &w);
            for isa in Isa::ALL {
                let got = row_predictive(isa, &rows, &w);
                assert_eq!(got.0.to_bits(), first.0.to_bits(), "{isa} n {n}: mean");
                assert_eq!(got.1.to_bits(), first.1.to_bits(), "{isa} n {n}: variance");
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]
        #[test]
        fn the_predictive_moments_match_the_sequential_two_pass_sums(
            n in 1usize..300,
            seed in 0u64..1000,
        ) {
            let (rows, w) = cloud(n, 6, seed);
            let c: Vec<f64> = rows
                .chunks_exact(6)
                .map(|t| t.iter().zip(&PHIS[0]).map(|(a, b)| a * b).sum())
                .collect();
            let mean: f64 = c.iter().zip(&w).map(|(c, w)| w * c).sum();
            let var: f64 = c.iter().zip(&w).map(|(c, w)| w * (c - mean) * (c - mean)).sum();
            let got = row_predictive(Isa::best(), &rows, &w);
            prop_assert!((got.0 - mean).abs() <= 1e-13, "{} vs {}", got.0, mean);
            prop_assert!((got.1 - var).abs() <= 1e-12 * (1.0 + var), "{} vs {}", got.1, var);
        }
    }

    #[test]
    fn the_update_pass_computes_the_sequential_likelihood_bit_for_bit() {
        // Per particle the log-likelihood is the sequential code's arithmetic.
        let sensor = SensorModel {
            noise_variance: 0.5,
            detection: DetectionModel::ALWAYS,
        };
        let (rows, _) = cloud(37, 6, 3);
        let b = blocks::<6>(&rows);
        let phi = [0.3, -0.2, 0.5, 0.1, 0.7, -0.4];
        let (mut lw, mut lt, mut w) = (vec![0.0; 37], vec![1.0; 37], vec![0.0; 37]);
        run_on(
            Isa::Avx512,
            Update::<6> {
                blocks: &b,
                log_weights: &mut lw,
                log_targets: &mut lt,
                weights: &mut w,
                phi,
                outcome: Outcome::Detected { confidence: 0.4 },
                sensor,
                shift: 0.0,
                k: [0.0; 6],
            },
        );
        for (p, theta) in rows.chunks_exact(6).enumerate() {
            let mut c = 0.0;
            for j in 0..6 {
                c += phi[j] * theta[j];
            }
            let r = 0.4 - c;
            let ll = -0.5 / 0.5 * r * r;
            assert_eq!(lw[p].to_bits(), ll.to_bits());
            assert_eq!(lt[p].to_bits(), (1.0 + ll).to_bits());
            assert!(ulps(w[p], ll.exp()) <= 1);
        }
    }
}
