//! The plant's one source of randomness: seeded, portable, fast Gaussian noise,
//! and a cheaper unit-variance white drive for its shaping filters.
//!
//! # Why it exists
//!
//! The virtual bench's plant must run at least 1000x real time at 10 kHz (at most
//! 100 ns per sample) and draws 16 standard normal deviates and 20 white-drive
//! deviates per sample (virgo-lab bench), so the deviates are a large share of
//! its budget. `rand_distr::StandardNormal` over
//! one xoshiro256++ makes every draw wait for the previous step of the one state
//! chain and runs a generic ziggurat per call. This module generates deviates in
//! blocks, from several independent state chains, with a ziggurat fused into the
//! generation loop, while keeping the plant's contract: the same seed gives a
//! bit-identical stream on every run and every machine. `cargo bench -p bpc-sim
//! --bench noise` measures it against that peer.
//!
//! # Generator
//!
//! Four xoshiro256++ streams (Blackman and Vigna; 256-bit state, period 2^256 - 1,
//! passes BigCrush and PractRand; the `++` scrambler leaves no linear artefacts in
//! the low bits, which matters because the magnitude's low bits come from them) are
//! stepped in lockstep in struct-of-arrays form, so the four state chains are
//! independent and overlap in the CPU instead of waiting for each other. Stream 0
//! is seeded exactly like `rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64`: its
//! state is the first four outputs of SplitMix64 started at the seed (never all
//! zero). Stream k+1 is stream k advanced by the published xoshiro256 jump
//! polynomial (2^128 steps), so the streams are provably non-overlapping stretches
//! of one xoshiro256++ sequence, each 2^128 draws long. A fifth stream, one more
//! jump ahead, is a scalar fallback that feeds only the rare slow path (below). In
//! a block, the raw word at position p comes from stream p mod 4.
//!
//! Streams 0 and 1 are stepped side by side on one SIMD register (`wide::u64x2`:
//! SSE2 on x86-64, a scalar fallback elsewhere; rotates as two shifts and an or),
//! streams 2 and 3 as plain scalars. The split is for speed alone (on SSE2 the
//! vector step is bound by the three vector ports and the scalar one runs on the
//! integer ports beside it: about 0.52 ns per word here against 0.68 for four
//! vector lanes and 0.8 for four scalar ones); the words are exactly those of the
//! scalar algorithm.
//!
//! A counter-based generator was considered and rejected: the cheap ones
//! (wyrand-style Weyl counters with one multiply) are not in xoshiro's class of
//! statistical evidence, and the strong ones (SplitMix64 itself, Philox) cost more
//! multiplies per word than xoshiro256++ costs in shifts and xors.
//!
//! # Transform
//!
//! A 256-layer ziggurat of Marsaglia and Tsang (2000) for the unnormalised density
//! f(x) = exp(-x^2/2), written for this module. Each raw 64-bit word gives a sign
//! (bit 63), a layer (bits 55..63) and a uniform magnitude (bits 0..52: the 52-bit
//! integer k gives (k + 1/2) 2^-52, a grid symmetric about 1/2 that never hits 0
//! or 1). About 98.5 % of draws are accepted by one multiply and one compare
//! against the layer's inner width; the block loop makes that compare on the
//! integer k against a per-entry threshold found by bisection at table time, which
//! decides exactly as the floating-point compare (the candidate grows
//! monotonically with k; tested at every threshold). The rest go out of line: the exact wedge test
//! against f for the upper layers, or Marsaglia's exact tail method (a = -ln(U1)/r,
//! b = -ln(U2), accept when 2b > a^2) beyond r = 3.654... for the base layer; a
//! rejected candidate is replaced by a fresh one from the fallback stream. Most
//! wedge tests are decided without `exp` by two straight lines that bracket f on
//! the wedge (the chord through its corners and the tangent at its midpoint; which
//! one is above depends on the curvature), with a 1e-12 margin so the lines only
//! decide where they are certainly right. The result is exactly Gaussian up to f64
//! rounding: no central-limit sums, no truncation. The tables are computed once,
//! at first use (a `LazyLock`), by bisecting r so that all 256 layers have the same
//! area to f64 precision.
//!
//! # Determinism contract
//!
//! Deviates are produced in blocks of [`BLOCK`]: position p of every block comes
//! from the same stream, and the fallback stream is consumed in block order.
//! [`Noise::normal`] pops from a buffered block and [`Noise::fill_normal`] drains
//! it and then generates whole blocks in place, and [`Noise::normals`] hands out
//! the next n deviates as a slice of the buffer (no copy; a slice that straddles
//! a block edge is made contiguous by moving the old block's unread end into a
//! spill room just before the new block), so the stream depends only on the
//! seed, never on how it is consumed: any mix of `normal()`, `fill_normal` and
//! `normals` calls of any lengths yields the same numbers as `normal()` alone,
//! and a `Clone` continues exactly where the original is. The white drive
//! ([`Noise::fill_white`], [`Noise::whites`]) has the same contract on its own
//! four streams (the four jumps after the Gaussian fallback), two deviates per
//! word. All arithmetic is IEEE-754 f64 with
//! no fused multiply-adds (Rust never contracts `a * b + c`), and `exp`, `ln` and
//! `erfc` come from the pure-Rust `libm` crate rather than the platform's C
//! library, so the stream is bit-identical on every machine.

use std::sync::LazyLock;

use wide::bytemuck::cast;
use wide::{f64x2, u64x2};

/// Number of deviates generated per refill: the unit of the determinism contract.
pub const BLOCK: usize = 256;

/// Independent xoshiro256++ streams stepped in lockstep.
const LANES: usize = 4;

/// Number of ziggurat layers (a power of two: the layer is 8 bits of the word).
const LAYERS: usize = 256;

/// The low 52 bits of a word: an f64 mantissa.
const MANTISSA: u64 = (1 << 52) - 1;

/// The bits of 1.0: or-ed onto a 52-bit mantissa, they make a float in [1, 2).
const ONE_BITS: u64 = 0x3ff0_0000_0000_0000;

/// 2^-53: converts a 53-bit integer into a fraction of one.
const TWO_POW_MINUS_53: f64 = 1.0 / (1u64 << 53) as f64;

/// The xoshiro256 jump polynomial: advancing by it equals 2^128 steps.
const JUMP: [u64; 4] = [
    0x180e_c6d3_3cfd_0aba,
    0xd5a6_1266_f0c9_392c,
    0xa958_2618_e03f_c9aa,
    0x39ab_dc45_29b1_661c,
];

/// SplitMix64 (Steele, Lea and Flood): expands a 64-bit seed into generator states.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
}

/// One scalar xoshiro256++ state.
#[derive(Debug, Clone)]
struct Xoshiro256pp([u64; 4]);

impl Xoshiro256pp {
    /// The state `rand_xoshiro`'s `seed_from_u64` would give.
    fn from_seed(seed: u64) -> Self {
        let mut sm = SplitMix64(seed);
        Xoshiro256pp([sm.next_u64(), sm.next_u64(), sm.next_u64(), sm.next_u64()])
    }

    fn next_u64(&mut self) -> u64 {
        xoshiro_step(&mut self.0)
    }

    /// Advance by 2^128 steps (the reference jump: a GF(2) polynomial in the step).
    fn jump(&mut self) {
        let mut acc = [0u64; 4];
        for word in JUMP {
            for bit in 0..64 {
                if (word >> bit) & 1 == 1 {
                    for (a, s) in acc.iter_mut().zip(self.0) {
                        *a ^= s;
                    }
                }
                self.next_u64();
            }
        }
        self.0 = acc;
    }

    /// A uniform in [0, 1) from the top 53 bits.
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * TWO_POW_MINUS_53
    }

    /// A uniform in (0, 1], safe to take the logarithm of.
    fn uniform_open0(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 * TWO_POW_MINUS_53
    }
}

/// [`LANES`] xoshiro256++ states: streams 0 and 1 side by side on SIMD registers
/// (`v[w]` holds word `w` of both), streams 2 and 3 as scalars (`s[j][w]` is word
/// `w` of stream `2 + j`). The split keeps both the vector and the scalar
/// execution units busy: on x86-64's SSE2 the vector step alone is limited by
/// its three vector ports, while the scalar step runs on the integer ports
/// beside it (measured: about 0.52 ns per word against 0.68 for four vector lanes).
#[derive(Debug, Clone, Copy)]
struct Lanes {
    v: [u64x2; 4],
    s: [[u64; 4]; LANES - 2],
}

/// `x` rotated left by `k` bits in each lane (SSE2 has no vector rotate).
#[inline(always)]
fn rotl(x: u64x2, k: u32) -> u64x2 {
    (x << k) | (x >> (64 - k))
}

/// One xoshiro256++ step of the scalar state `s`, returning its output word.
#[inline(always)]
fn xoshiro_step(s: &mut [u64; 4]) -> u64 {
    let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
    let t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = s[3].rotate_left(45);
    out
}

impl Lanes {
    fn from_streams(streams: &[Xoshiro256pp; LANES]) -> Self {
        Lanes {
            v: std::array::from_fn(|w| u64x2::new([streams[0].0[w], streams[1].0[w]])),
            s: [streams[2].0, streams[3].0],
        }
    }

    /// Step all streams once and return their output words: streams 0 and 1 on a
    /// register, then streams 2 and 3 (the scalar step, lane-wise).
    #[inline(always)]
    fn step(&mut self) -> (u64x2, [u64; LANES - 2]) {
        let [s0, s1, s2, s3] = &mut self.v;
        let out = rotl(*s0 + *s3, 23) + *s0;
        let t = *s1 << 17;
        *s2 ^= *s0;
        *s3 ^= *s1;
        *s1 ^= *s2;
        *s0 ^= *s3;
        *s2 ^= t;
        *s3 = rotl(*s3, 45);
        let [a, b] = &mut self.s;
        (out, [xoshiro_step(a), xoshiro_step(b)])
    }

    /// [`Lanes::step`] as scalar words, stream 0 first.
    #[cfg(test)]
    fn step_words(&mut self) -> [u64; LANES] {
        let (pair, [w2, w3]) = self.step();
        let [w0, w1] = pair.to_array();
        [w0, w1, w2, w3]
    }
}

/// f(x) = exp(-x^2/2), the unnormalised standard normal density (portable `libm`).
fn density(x: f64) -> f64 {
    libm::exp(-0.5 * x * x)
}

/// The ziggurat's tables, for layers `i` in `0..LAYERS`: layer 0 is the base
/// (a rectangle of width `x[0]` and height f(r), holding the tail beyond r), layer
/// `i >= 1` is the box of width `x[i]` between heights f(x[i]) and f(x[i+1]).
/// All layers have the same area.
#[derive(Debug)]
struct Ziggurat {
    /// Layer edges `x[0..=LAYERS]`: `x[0]` = area / f(r), `x[1]` = r, `x[LAYERS]` = 0.
    x: [f64; LAYERS + 1],
    /// Heights f(x[i]); `f[0]` = 0 (the base layer starts at the axis), `f[LAYERS]` = 1.
    f: [f64; LAYERS + 1],
    /// The fast path's lookups, by sign bit and layer (the top 9 bits of the raw
    /// word): `signed_x[i] = x[i]` and `signed_x[LAYERS + i] = -x[i]`, so the width
    /// carries the candidate's sign; `accept[i] = accept[LAYERS + i] = x[i+1]`.
    signed_x: [f64; 2 * LAYERS],
    accept: [f64; 2 * LAYERS],
    /// The same test on the raw word's 52 magnitude bits k, for the SIMD block:
    /// the candidate is accepted at once exactly when `k < accept_k[sign_layer]`
    /// (the candidate's magnitude grows with k, so the floating-point test above
    /// has one threshold per entry; see [`first_rejected`]).
    accept_k: [u64; 2 * LAYERS],
    /// Per layer `i >= 1`, straight lines bracketing f over the wedge
    /// `x[i+1] <= |x| <= x[i]`, so most wedge tests need no `exp`.
    squeeze: [Squeeze; LAYERS],
}

/// Two lines bounding f on one wedge, each `height(|x|) = at + slope * |x|`: the
/// chord through the wedge's corners and the tangent at its midpoint. Where f is
/// convex (|x| >= 1) the tangent is below f and the chord above; where f is
/// concave (|x| <= 1) the other way round; a wedge straddling 1 has no squeeze.
#[derive(Debug, Clone, Copy, Default)]
struct Squeeze {
    below: Line,
    above: Line,
    /// False for the base layer and the wedge straddling |x| = 1.
    usable: bool,
}

#[derive(Debug, Clone, Copy, Default)]
struct Line {
    at: f64,
    slope: f64,
}

impl Line {
    fn height(self, abs_x: f64) -> f64 {
        self.at + self.slope * abs_x
    }
}

/// Absolute safety margin of the squeeze tests: far above the rounding error of
/// the lines (about 1e-16 on heights of at most 1), so the lines decide only
/// where they are certainly right and f itself decides the rest exactly.
const SQUEEZE_MARGIN: f64 = 1e-12;

impl Ziggurat {
    /// The tail start r (the right edge of layer 1).
    fn r(&self) -> f64 {
        self.x[1]
    }

    /// Layer edges for tail start `r`, and how far the top layer misses the common
    /// area: > 0 when the layers reach the peak too early (r too small), < 0 when
    /// they fall short (r too large).
    fn edges(r: f64) -> ([f64; LAYERS + 1], f64, f64) {
        let tail = (std::f64::consts::PI / 2.0).sqrt() * libm::erfc(r / std::f64::consts::SQRT_2);
        let area = r * density(r) + tail;
        let mut x = [0.0; LAYERS + 1];
        x[0] = area / density(r);
        x[1] = r;
        for i in 1..LAYERS - 1 {
            let y = density(x[i]) + area / x[i];
            if y >= 1.0 {
                return (x, area, 1.0);
            }
            x[i + 1] = (-2.0 * libm::log(y)).sqrt();
        }
        let top = LAYERS - 1;
        (x, area, density(x[top]) + area / x[top] - 1.0)
    }

    fn new() -> Self {
        let (mut lo, mut hi) = (3.0f64, 4.5f64);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if Self::edges(mid).2 > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let (mut x, _, _) = Self::edges(hi);
        x[LAYERS] = 0.0;
        let mut f = [0.0; LAYERS + 1];
        for i in 1..LAYERS {
            f[i] = density(x[i]);
        }
        f[LAYERS] = 1.0;
        let (mut signed_x, mut accept) = ([0.0; 2 * LAYERS], [0.0; 2 * LAYERS]);
        for i in 0..LAYERS {
            signed_x[i] = x[i];
            signed_x[LAYERS + i] = -x[i];
            accept[i] = x[i + 1];
            accept[LAYERS + i] = x[i + 1];
        }
        let accept_k = std::array::from_fn(|e| first_rejected(signed_x[e], accept[e]));
        let mut squeeze = [Squeeze::default(); LAYERS];
        for (i, sq) in squeeze.iter_mut().enumerate().skip(1) {
            let (outer, inner) = (x[i], x[i + 1]);
            let chord_slope = (f[i + 1] - f[i]) / (inner - outer);
            let chord = Line {
                at: f[i] - chord_slope * outer,
                slope: chord_slope,
            };
            let mid = 0.5 * (outer + inner);
            let tangent_slope = -mid * density(mid);
            let tangent = Line {
                at: density(mid) - tangent_slope * mid,
                slope: tangent_slope,
            };
            *sq = if inner >= 1.0 {
                Squeeze {
                    below: tangent,
                    above: chord,
                    usable: true,
                }
            } else if outer <= 1.0 {
                Squeeze {
                    below: chord,
                    above: tangent,
                    usable: true,
                }
            } else {
                Squeeze::default()
            };
        }
        Ziggurat {
            x,
            f,
            signed_x,
            accept,
            accept_k,
            squeeze,
        }
    }

    /// Split a raw word into its layer, a candidate in (-x[layer], x[layer]), and
    /// the width under which the candidate is accepted at once.
    ///
    /// Bit 63 is the sign, bits 55..63 the layer, bits 0..52 the magnitude: the
    /// 52-bit integer k gives the uniform (k + 1/2) 2^-52, a grid symmetric about
    /// 1/2 that never hits 0 or 1, computed exactly as (1 + k 2^-52) - (1 - 2^-53).
    /// (Low and high bits are placed so one shift and two masks split the word.)
    #[inline(always)]
    fn candidate(&self, word: u64) -> (usize, f64, f64) {
        let sign_layer = (word >> 55) as usize;
        let uniform = magnitude_uniform(word & MANTISSA);
        (
            sign_layer & (LAYERS - 1),
            uniform * self.signed_x[sign_layer],
            self.accept[sign_layer],
        )
    }

    /// The ziggurat for one raw word, scalar: the reference [`Source::block`]
    /// computes lane-wise (tested bit for bit).
    #[cfg(test)]
    fn deviate(&self, word: u64, fallback: &mut Xoshiro256pp) -> f64 {
        let (_, x, accept) = self.candidate(word);
        if x.abs() < accept {
            x
        } else {
            self.slow(word, fallback)
        }
    }

    /// Finish a candidate (from `word`) that missed the fast path: the exact wedge
    /// or tail test, then fresh candidates from `fallback` until one is accepted.
    #[cold]
    #[inline(never)]
    fn slow(&self, mut word: u64, fallback: &mut Xoshiro256pp) -> f64 {
        loop {
            let (layer, x, accept) = self.candidate(word);
            if x.abs() < accept {
                return x;
            }
            if layer == 0 {
                return self.tail(x.is_sign_negative(), fallback);
            }
            let y = self.f[layer] + fallback.uniform() * (self.f[layer + 1] - self.f[layer]);
            let sq = self.squeeze[layer];
            let abs_x = x.abs();
            if sq.usable && y < sq.below.height(abs_x) - SQUEEZE_MARGIN {
                return x;
            }
            let surely_above = sq.usable && y > sq.above.height(abs_x) + SQUEEZE_MARGIN;
            if !surely_above && y < density(x) {
                return x;
            }
            word = fallback.next_u64();
        }
    }

    /// A deviate from the normal tail beyond r (Marsaglia 1964), with the given sign.
    fn tail(&self, negative: bool, fallback: &mut Xoshiro256pp) -> f64 {
        let r = self.r();
        loop {
            let a = -libm::log(fallback.uniform_open0()) / r;
            let b = -libm::log(fallback.uniform_open0());
            if 2.0 * b > a * a {
                return if negative { -(r + a) } else { r + a };
            }
        }
    }
}

/// The uniform `(k + 1/2) 2^-52` of the 52-bit magnitude integer `k`, computed
/// exactly as `(1 + k 2^-52) - (1 - 2^-53)`.
#[inline(always)]
fn magnitude_uniform(k: u64) -> f64 {
    f64::from_bits(k | ONE_BITS) - (1.0 - TWO_POW_MINUS_53)
}

/// The smallest 52-bit magnitude integer `k` whose candidate `magnitude_uniform(k)
/// * width` is not accepted by `|x| < accept` (2^52 if none): the candidate is
/// non-decreasing in k (both IEEE operations are monotone), so the accepted
/// integers are exactly `0..first_rejected`, found by bisection.
fn first_rejected(width: f64, accept: f64) -> u64 {
    let rejected = |k: u64| (magnitude_uniform(k) * width).abs() >= accept;
    let (mut lo, mut hi) = (0u64, MANTISSA + 1);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if rejected(mid) {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    lo
}

static ZIGGURAT: LazyLock<Ziggurat> = LazyLock::new(Ziggurat::new);

/// The generator state proper (without the output buffer, so a block can be
/// generated into the buffer or straight into a caller's slice).
#[derive(Debug, Clone)]
struct Source {
    lanes: Lanes,
    fallback: Xoshiro256pp,
}

impl Source {
    fn new(seed: u64) -> Self {
        let mut stream = Xoshiro256pp::from_seed(seed);
        let mut streams = [const { Xoshiro256pp([0; 4]) }; LANES];
        for slot in &mut streams {
            *slot = stream.clone();
            stream.jump();
        }
        Source {
            lanes: Lanes::from_streams(&streams),
            fallback: stream,
        }
    }

    /// The next block of deviates: generation and the ziggurat's fast path fused in
    /// one pass, so the raw words never leave registers. Per word this is exactly
    /// [`Ziggurat::deviate`] (the same IEEE operations; the accept test on the
    /// integer magnitude decides as the floating-point one, see
    /// [`Ziggurat::accept_k`]), and the rare misses go to [`Ziggurat::slow`] in
    /// position order, so the fallback stream is consumed as before. (The
    /// transform is scalar on purpose: with the words in integer registers it
    /// takes fewer instructions than on SSE2 vectors, which lack gathers and
    /// 64-bit compares; measured 1.48 against 1.53 ns per deviate.)
    fn block(&mut self, out: &mut [f64; BLOCK]) {
        let zig = &*ZIGGURAT;
        let mut lanes = self.lanes;
        for chunk in out.chunks_exact_mut(LANES) {
            let (pair, scalar) = lanes.step();
            let [w0, w1] = pair.to_array();
            for (slot, w) in chunk.iter_mut().zip([w0, w1, scalar[0], scalar[1]]) {
                let e = (w >> 55) as usize;
                let k = w & MANTISSA;
                *slot = magnitude_uniform(k) * zig.signed_x[e];
                if k >= zig.accept_k[e] {
                    *slot = zig.slow(w, &mut self.fallback);
                }
            }
        }
        self.lanes = lanes;
    }
}

/// Room in front of the buffered block for the unread end of the previous one,
/// so a slice that straddles a block edge is still contiguous.
const SPILL: usize = BLOCK;

/// The buffer: `[SPILL..]` is the current block, `[..SPILL]` the spill room (its
/// own type so `Debug` does not print 512 numbers).
#[derive(Clone)]
struct Buf([f64; SPILL + BLOCK]);

impl std::fmt::Debug for Buf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Buf([f64; {}])", SPILL + BLOCK)
    }
}

/// A generator of whole blocks of deviates.
trait BlockSource {
    fn block(&mut self, out: &mut [f64; BLOCK]);
}

impl BlockSource for Source {
    fn block(&mut self, out: &mut [f64; BLOCK]) {
        Source::block(self, out);
    }
}

/// One block source behind a buffered block, so the sequence depends only on
/// the source, never on how it is consumed.
#[derive(Debug, Clone)]
struct Buffered<S> {
    source: S,
    buf: Buf,
    /// Index in `buf` of the next unread deviate, in `SPILL..=SPILL + BLOCK`
    /// (`SPILL + BLOCK` when the block is used up).
    next: usize,
    /// Scratch for [`Buffered::take`] of more than a block (never needed by the plant).
    large: Vec<f64>,
}

impl<S: BlockSource> Buffered<S> {
    fn new(source: S) -> Self {
        Buffered {
            source,
            buf: Buf([0.0; SPILL + BLOCK]),
            next: SPILL + BLOCK,
            large: Vec::new(),
        }
    }

    /// Generate the next block into the block part of the buffer.
    fn refill(&mut self) {
        let block: &mut [f64; BLOCK] = (&mut self.buf.0[SPILL..])
            .try_into()
            .expect("the block part is BLOCK long");
        self.source.block(block);
    }

    #[inline]
    fn one(&mut self) -> f64 {
        match self.buf.0.get(self.next) {
            Some(&x) => {
                self.next += 1;
                x
            }
            None => self.refill_and_take(),
        }
    }

    #[cold]
    #[inline(never)]
    fn refill_and_take(&mut self) -> f64 {
        self.refill();
        self.next = SPILL + 1;
        self.buf.0[SPILL]
    }

    /// The next `n` deviates as one slice, without copying them out: the same
    /// numbers as `n` calls of [`Buffered::one`].
    #[inline]
    fn take(&mut self, n: usize) -> &[f64] {
        let start = self.next;
        if n <= SPILL + BLOCK - start {
            self.next = start + n;
            &self.buf.0[start..start + n]
        } else {
            self.take_across(n)
        }
    }

    /// [`Buffered::take`] past the end of the block: the unread rest moves into
    /// the spill room just before the block, a fresh block is generated behind
    /// it, and the slice spans both.
    #[inline(never)]
    fn take_across(&mut self, n: usize) -> &[f64] {
        if n > BLOCK {
            let mut large = std::mem::take(&mut self.large);
            large.resize(n, 0.0);
            self.fill(&mut large);
            self.large = large;
            return &self.large;
        }
        let left = SPILL + BLOCK - self.next;
        let start = SPILL - left;
        self.buf.0.copy_within(self.next.., start);
        self.refill();
        self.next = start + n;
        &self.buf.0[start..start + n]
    }

    fn fill(&mut self, out: &mut [f64]) {
        let buffered = &self.buf.0[self.next..];
        let n = buffered.len().min(out.len());
        out[..n].copy_from_slice(&buffered[..n]);
        self.next += n;
        let mut blocks = out[n..].chunks_exact_mut(BLOCK);
        for chunk in &mut blocks {
            let chunk: &mut [f64; BLOCK] =
                chunk.try_into().expect("chunks_exact gives whole blocks");
            self.source.block(chunk);
        }
        let rest = blocks.into_remainder();
        if !rest.is_empty() {
            self.refill();
            rest.copy_from_slice(&self.buf.0[SPILL..SPILL + rest.len()]);
            self.next = SPILL + rest.len();
        }
    }
}

/// The white drive: [`LANES`] more xoshiro256++ streams, each 64-bit word giving
/// two deviates uniform on `(-√3, √3)` (zero mean, unit variance) from its low and
/// high 32 bits: `((h as i32) + ½) · √12 / 2³²` (a grid symmetric about 0).
#[derive(Debug, Clone)]
struct WhiteSource {
    lanes: Lanes,
}

/// `√12 / 2³²`: a signed 32-bit integer (+ ½) to a unit-variance uniform.
const WHITE_SCALE: f64 = 3.464_101_615_137_754_6 / 4_294_967_296.0;

impl BlockSource for WhiteSource {
    /// Per step, streams 0 and 1 on their register and streams 2 and 3 packed
    /// into one: per register of two words `(w0, w1)` the 32-bit halves are read
    /// as `i32` in the order low w0, high w0, low w1, high w1 (on big-endian
    /// targets the halves are swapped first, so the order is the same everywhere)
    /// and converted two at a time (exact: every `i32` and every `i32 + ½` is an
    /// f64, so only the final multiply rounds, as in the scalar formula).
    fn block(&mut self, out: &mut [f64; BLOCK]) {
        let mut lanes = self.lanes;
        let half = f64x2::splat(0.5);
        let scale = f64x2::splat(WHITE_SCALE);
        let convert = |h: u64x2| (f64x2::from_i32x4_lower2(cast(h)) + half) * scale;
        for chunk in out.chunks_exact_mut(2 * LANES) {
            let (pair, [w2, w3]) = lanes.step();
            for (quad, word) in chunk.chunks_exact_mut(4).zip([pair, u64x2::new([w2, w3])]) {
                #[cfg(target_endian = "big")]
                let word = rotl(word, 32);
                quad[..2].copy_from_slice(convert(word).as_array());
                quad[2..].copy_from_slice(convert(word.unpack_hi(word)).as_array());
            }
        }
        self.lanes = lanes;
    }
}

/// Seeded noise source: standard normal deviates ([`Noise::normal`],
/// [`Noise::fill_normal`], [`Noise::normals`]) and a unit-variance white drive for
/// shaping filters ([`Noise::fill_white`], [`Noise::whites`]), two sequences that each depend only on the seed (see
/// the module doc for the generators and the contract).
#[derive(Debug, Clone)]
pub struct Noise {
    gauss: Buffered<Source>,
    white: Buffered<WhiteSource>,
}

impl Noise {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        let source = Source::new(seed);
        // The white streams start one jump past the Gaussian fallback stream.
        let mut stream = source.fallback.clone();
        let mut streams = [const { Xoshiro256pp([0; 4]) }; LANES];
        for slot in &mut streams {
            stream.jump();
            *slot = stream.clone();
        }
        Noise {
            gauss: Buffered::new(source),
            white: Buffered::new(WhiteSource {
                lanes: Lanes::from_streams(&streams),
            }),
        }
    }

    /// One standard normal deviate.
    #[inline]
    pub fn normal(&mut self) -> f64 {
        self.gauss.one()
    }

    /// Fill `out` with the next `out.len()` deviates: the same numbers as that many
    /// calls of [`Noise::normal`], generated in bulk.
    pub fn fill_normal(&mut self, out: &mut [f64]) {
        self.gauss.fill(out);
    }

    /// Fill `out` with the next `out.len()` deviates of the white drive: zero
    /// mean, unit variance, uniform on `(-√3, √3)`, independent of each other and
    /// of the Gaussian sequence. For inputs of shaping filters only: the spectrum
    /// of a filtered white sequence depends only on its variance, and its output is
    /// Gaussian by the central limit theorem when the filter averages over many
    /// samples (see `plant::jitter`). Cheaper than a Gaussian deviate: two per
    /// generator word and no transform.
    pub fn fill_white(&mut self, out: &mut [f64]) {
        self.white.fill(out);
    }

    /// The next `n` standard normal deviates as a slice, without copying: the
    /// same numbers as [`Noise::fill_normal`] of `n` would give (the sequence is
    /// shared with [`Noise::normal`] and [`Noise::fill_normal`]). Cheapest for
    /// small `n` (up to [`BLOCK`] the slice lies in the buffer, contiguous even
    /// across a block edge; beyond, a scratch vector is filled).
    #[inline]
    pub fn normals(&mut self, n: usize) -> &[f64] {
        self.gauss.take(n)
    }

    /// The next `n` deviates of the white drive as a slice, without copying: the
    /// same numbers as [`Noise::fill_white`] of `n` would give, on the same
    /// terms as [`Noise::normals`].
    #[inline]
    pub fn whites(&mut self, n: usize) -> &[f64] {
        self.white.take(n)
    }

    /// [`Noise::normals`] of `normals` and [`Noise::whites`] of `whites` at once,
    /// for a caller that needs both slices together (each alone borrows the whole
    /// generator); the same numbers as the two calls.
    #[inline]
    pub fn normals_and_whites(&mut self, normals: usize, whites: usize) -> (&[f64], &[f64]) {
        (self.gauss.take(normals), self.white.take(whites))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngCore, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    /// About a million deviates: the statistical bounds below are written for this N.
    const N: usize = 1 << 20;

    fn sample(seed: u64, n: usize) -> Vec<f64> {
        let mut out = vec![0.0; n];
        Noise::new(seed).fill_normal(&mut out);
        out
    }

    fn bits(xs: &[f64]) -> Vec<u64> {
        xs.iter().map(|x| x.to_bits()).collect()
    }

    /// Standard normal CDF via the portable `libm::erf`.
    fn phi(x: f64) -> f64 {
        0.5 * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
    }

    /// P(|X| > t) for a standard normal X.
    fn two_sided_tail(t: f64) -> f64 {
        libm::erfc(t / std::f64::consts::SQRT_2)
    }

    #[test]
    fn streams_are_xoshiro256pp_seeded_like_rand_xoshiro_and_jumped_apart() {
        let seed = 0x5eed_0fb9;
        let mut source = Source::new(seed);
        let mut words = [0u64; BLOCK];
        for step in 0..BLOCK / LANES {
            words[step * LANES..(step + 1) * LANES].copy_from_slice(&source.lanes.step_words());
        }
        let mut reference = Xoshiro256PlusPlus::seed_from_u64(seed);
        for lane in 0..LANES {
            let mut r = reference.clone();
            for step in 0..BLOCK / LANES {
                assert_eq!(
                    words[step * LANES + lane],
                    r.next_u64(),
                    "lane {lane} step {step}"
                );
            }
            reference.jump();
        }
        // The fallback is the fifth jumped stream.
        assert_eq!(source.fallback.next_u64(), reference.next_u64());
    }

    /// Scalar copies of a source's streams: lane `k` and the fallback.
    fn scalar_streams(seed: u64) -> ([Xoshiro256pp; LANES], Xoshiro256pp) {
        let mut stream = Xoshiro256pp::from_seed(seed);
        let lanes = std::array::from_fn(|_| {
            let lane = stream.clone();
            stream.jump();
            lane
        });
        (lanes, stream)
    }

    // The SIMD block is the scalar algorithm lane by lane: position p from stream
    // p mod 4 through `Ziggurat::deviate`, misses drawing on the fallback in
    // position order. 64 blocks hold about 250 wedge misses and a few tail draws.
    #[test]
    fn simd_blocks_equal_the_scalar_ziggurat_over_scalar_streams() {
        let seed = 123;
        let got = sample(seed, 64 * BLOCK);
        let (mut lanes, mut fallback) = scalar_streams(seed);
        let zig = &*ZIGGURAT;
        let mut misses = 0;
        let want: Vec<f64> = (0..64 * BLOCK)
            .map(|p| {
                let word = lanes[p % LANES].next_u64();
                let (_, x, accept) = zig.candidate(word);
                misses += usize::from(x.abs() >= accept);
                zig.deviate(word, &mut fallback)
            })
            .collect();
        assert!(misses > 100, "only {misses} slow-path draws");
        assert!(got.iter().any(|x| x.abs() > zig.r()), "no tail draw");
        assert_eq!(bits(&got), bits(&want));
    }

    // The white block likewise: stream k's word at step t gives positions
    // 8t + 2k (low half) and 8t + 2k + 1 (high half) as (h as i32 + 1/2) sqrt12/2^32.
    // The white streams are the four jumps after the Gaussian fallback.
    #[test]
    fn simd_white_blocks_equal_the_scalar_formula_over_scalar_streams() {
        let seed = 321;
        let got = white(seed, 4 * BLOCK + 8);
        let (_, mut stream) = scalar_streams(seed);
        let mut lanes: [Xoshiro256pp; LANES] = std::array::from_fn(|_| {
            stream.jump();
            stream.clone()
        });
        let half = |h: u32| (f64::from(h as i32) + 0.5) * WHITE_SCALE;
        let mut want = Vec::new();
        while want.len() < got.len() {
            for lane in &mut lanes {
                let word = lane.next_u64();
                want.extend([half(word as u32), half((word >> 32) as u32)]);
            }
        }
        assert_eq!(bits(&got), bits(&want));
    }

    // The stream is part of the plant's contract (recorded runs replay from their
    // seed), so it is pinned: the exact bits of seed 0's deviates 0..4, 255, 256
    // and 999 as this code produced them on x86-64. A change of algorithm, table
    // or libm that moves any bit fails here. Deviates 0..4 are also re-derived
    // independently by `ci/noise_reference.py` (SplitMix64, xoshiro256++ with jumps,
    // the table bisection with Python's own exp/log/erfc), which must agree to 1e-14
    // (`ci/check-fixtures.sh` checks it); the last bits may differ where the tables
    // come from another exp/log.
    #[test]
    fn seed_zero_stream_is_pinned() {
        let xs = sample(0, 1000);
        let independent = [
            0.589_180_527_258_218_1,
            0.981_199_382_247_985_5,
            0.355_530_735_512_696,
            1.411_016_885_517_540_2,
        ];
        for (x, r) in xs.iter().zip(independent) {
            assert!((x - r).abs() < 1e-14, "{x} vs independent {r}");
        }
        let pinned: [(usize, u64); 7] = [
            (0, 0x3fe2_da91_1f00_7361),
            (1, 0x3fef_65fc_3f33_893f),
            (2, 0x3fd6_c103_fc6f_fda5),
            (3, 0x3ff6_9386_7116_6d04),
            (255, 0xbff2_0c3e_1ece_0d5b),
            (256, 0xbfd5_5777_e9e6_efe6),
            (999, 0x3ff5_6040_c4ef_aa7d),
        ];
        for (i, bits) in pinned {
            assert_eq!(xs[i].to_bits(), bits, "deviate {i} = {}", xs[i]);
        }
    }

    #[test]
    fn same_seed_gives_the_same_stream() {
        assert_eq!(bits(&sample(42, 10_000)), bits(&sample(42, 10_000)));
    }

    #[test]
    fn different_seeds_give_different_streams() {
        let streams: Vec<Vec<u64>> = [0u64, 1, 2, 42, u64::MAX]
            .iter()
            .map(|&s| bits(&sample(s, 2_000)))
            .collect();
        for (a, sa) in streams.iter().enumerate() {
            for sb in &streams[a + 1..] {
                let same = sa.iter().zip(sb).filter(|(x, y)| x == y).count();
                assert_eq!(same, 0, "two seeds share {same} of 2000 deviates");
            }
        }
    }

    #[test]
    fn any_mix_of_normal_and_fill_normal_gives_the_same_stream() {
        let total = 5 * BLOCK + 77;
        let mut one_by_one = Noise::new(9);
        let reference: Vec<u64> = (0..total).map(|_| one_by_one.normal().to_bits()).collect();

        // Lengths straddle block boundaries from every side; 0 means one `normal()`.
        let pattern = [3usize, 0, 250, 0, 0, 256, 1, 257, 0, 511, 0, 13, 1000];
        let mut mixed = Noise::new(9);
        let mut got = Vec::new();
        for &len in pattern.iter().cycle() {
            if got.len() >= total {
                break;
            }
            if len == 0 {
                got.push(mixed.normal());
            } else {
                let mut buf = vec![0.0; len.min(total - got.len())];
                mixed.fill_normal(&mut buf);
                got.extend_from_slice(&buf);
            }
        }
        assert_eq!(bits(&got), reference);
        // An empty fill consumes nothing.
        let mut a = Noise::new(3);
        let mut b = Noise::new(3);
        a.fill_normal(&mut []);
        assert_eq!(a.normal().to_bits(), b.normal().to_bits());
    }

    // Slices of every length class: small ones that straddle block edges (16 and
    // 18 are the plant's; 256 / 16 is whole but 256 / 18 is not), none, exactly a
    // block, a block plus one (the scratch path), interleaved with the other calls.
    const TAKES: [usize; 14] = [16, 18, 0, 255, 1, 256, 16, 257, 3, 18, 600, 16, 100, 18];

    #[test]
    fn normals_slices_give_the_same_stream_as_one_by_one() {
        let total = 12 * BLOCK;
        let mut one_by_one = Noise::new(17);
        let reference: Vec<u64> = (0..total).map(|_| one_by_one.normal().to_bits()).collect();
        let mut noise = Noise::new(17);
        let mut got = Vec::new();
        for (i, &n) in TAKES.iter().cycle().enumerate() {
            if got.len() + n + 5 > total {
                break;
            }
            let slice = noise.normals(n);
            assert_eq!(slice.len(), n);
            got.extend_from_slice(slice);
            match i % 3 {
                0 => got.push(noise.normal()),
                1 => {
                    let mut buf = [0.0; 5];
                    noise.fill_normal(&mut buf);
                    got.extend(buf);
                }
                _ => {}
            }
        }
        assert!(got.len() > 8 * BLOCK);
        assert_eq!(bits(&got), reference[..got.len()]);
    }

    #[test]
    fn whites_slices_give_the_same_stream_as_fill_white() {
        let total = 12 * BLOCK;
        let reference = bits(&white(23, total));
        let mut noise = Noise::new(23);
        let mut got = Vec::new();
        for &n in TAKES.iter().cycle() {
            if got.len() + n > total {
                break;
            }
            got.extend_from_slice(noise.whites(n));
            // Gaussian draws do not move the white sequence.
            noise.normals(7);
        }
        assert!(got.len() > 8 * BLOCK);
        assert_eq!(bits(&got), reference[..got.len()]);
    }

    #[test]
    fn normals_and_whites_match_the_separate_slices() {
        let (mut both, mut apart) = (Noise::new(29), Noise::new(29));
        for _ in 0..40 {
            let (g, w) = both.normals_and_whites(16, 18);
            let (g, w) = (bits(g), bits(w));
            assert_eq!(g, bits(apart.normals(16)));
            assert_eq!(w, bits(apart.whites(18)));
        }
    }

    #[test]
    fn a_clone_continues_identically() {
        let mut original = Noise::new(11);
        for _ in 0..300 {
            original.normal();
        }
        let mut copy = original.clone();
        let a: Vec<u64> = (0..1_000).map(|_| original.normal().to_bits()).collect();
        let b: Vec<u64> = (0..1_000).map(|_| copy.normal().to_bits()).collect();
        assert_eq!(a, b);
    }

    #[test]
    fn ziggurat_layers_have_equal_areas_and_meet_the_peak() {
        let z = &*ZIGGURAT;
        let r = z.r();
        assert!((r - 3.654_152_885_361_009).abs() < 1e-9, "r = {r}");
        let tail = (std::f64::consts::PI / 2.0).sqrt() * libm::erfc(r / std::f64::consts::SQRT_2);
        let area = r * density(r) + tail;
        assert!((z.x[0] * density(r) - area).abs() < 1e-15);
        for i in 1..LAYERS {
            assert!(z.x[i + 1] < z.x[i], "edges decrease at {i}");
            let layer = z.x[i] * (z.f[i + 1] - z.f[i]);
            assert!(
                (layer - area).abs() < 1e-12 * area,
                "layer {i}: area {layer} vs {area}"
            );
        }
    }

    // The integer thresholds decide exactly as the floating-point test: at every
    // entry the last accepted integer passes |x| < accept and the first rejected
    // one fails it (monotonicity does the rest). The top layer (accept width 0)
    // accepts nothing at once; every other entry accepts most of its integers.
    #[test]
    fn integer_accept_thresholds_match_the_floating_point_test() {
        let z = &*ZIGGURAT;
        for e in 0..2 * LAYERS {
            let k = z.accept_k[e];
            let x = |k: u64| magnitude_uniform(k) * z.signed_x[e];
            if e % LAYERS == LAYERS - 1 {
                assert_eq!(k, 0, "top layer");
                continue;
            }
            assert!(
                k > MANTISSA / 2 && k <= MANTISSA,
                "entry {e}: threshold {k}"
            );
            assert!(x(k - 1).abs() < z.accept[e], "entry {e}: {k} - 1 rejected");
            assert!(x(k).abs() >= z.accept[e], "entry {e}: {k} accepted");
        }
    }

    #[test]
    fn squeeze_lines_bracket_the_density_on_every_wedge() {
        let z = &*ZIGGURAT;
        let usable = z.squeeze.iter().filter(|sq| sq.usable).count();
        assert_eq!(
            usable,
            LAYERS - 2,
            "all but the base and the straddling layer"
        );
        for (i, sq) in z.squeeze.iter().enumerate().filter(|(_, sq)| sq.usable) {
            for step in 0..=64 {
                let ax = z.x[i + 1] + (z.x[i] - z.x[i + 1]) * step as f64 / 64.0;
                let f = density(ax);
                assert!(
                    sq.below.height(ax) - SQUEEZE_MARGIN < f,
                    "layer {i} at {ax}"
                );
                assert!(
                    f < sq.above.height(ax) + SQUEEZE_MARGIN,
                    "layer {i} at {ax}"
                );
            }
        }
    }

    // Histogram of |x| in 45 bins of width 0.1 on [0, 4.5) plus one overflow bin,
    // against the counts the normal CDF predicts: Pearson's chi-square with 45
    // degrees of freedom has mean 45 and standard deviation sqrt(90) = 9.5; the
    // bound is mean + 5 sd = 92.4. Bins this narrow resolve single layers (they
    // are 0.01 to 0.3 wide), so an error confined to a few wedges shows here.
    #[test]
    fn histogram_of_magnitudes_matches_the_normal() {
        let xs = sample(4_242, N);
        let bins = 45;
        let mut counts = vec![0usize; bins + 1];
        for x in &xs {
            counts[((x.abs() / 0.1) as usize).min(bins)] += 1;
        }
        let chi2: f64 = counts
            .iter()
            .enumerate()
            .map(|(b, &c)| {
                let lo = b as f64 * 0.1;
                let p = if b == bins {
                    two_sided_tail(lo)
                } else {
                    two_sided_tail(lo) - two_sided_tail(lo + 0.1)
                };
                let expected = p * N as f64;
                (c as f64 - expected).powi(2) / expected
            })
            .sum();
        assert!(
            chi2 < 45.0 + 5.0 * 90f64.sqrt(),
            "chi-square {chi2} (45 dof)"
        );
    }

    // Moments of N standard normal deviates about the known mean 0: the sample mean
    // of x^k has standard deviation sqrt((E x^2k - (E x^k)^2) / N), i.e.
    //   k=1: sqrt(1/N)      k=2: sqrt((3-1)/N)      k=3: sqrt(15/N)
    //   k=4: sqrt((105-9)/N)
    // (E x^2 = 1, E x^4 = 3, E x^6 = 15, E x^8 = 105). The bounds are 5 of these
    // standard deviations (about 1 in 1.7 million to fail by chance each).
    #[test]
    fn first_four_moments_match_the_standard_normal() {
        let xs = sample(20_260_101, N);
        let n = N as f64;
        let mean_of = |k: i32| xs.iter().map(|x| x.powi(k)).sum::<f64>() / n;
        let checks = [(1, 0.0, 1.0), (2, 1.0, 2.0), (3, 0.0, 15.0), (4, 3.0, 96.0)];
        for (k, expected, var) in checks {
            let got = mean_of(k);
            let bound = 5.0 * (var / n).sqrt();
            assert!(
                (got - expected).abs() < bound,
                "E x^{k} = {got}, expected {expected} +- {bound}"
            );
        }
    }

    // Kolmogorov-Smirnov: sqrt(N) D is asymptotically Kolmogorov-distributed, with
    // P(sqrt(N) D > 1.949) = 0.001. At N = 2^20 that bounds D by 0.0019.
    #[test]
    fn kolmogorov_smirnov_distance_to_the_normal_cdf_is_small() {
        let mut xs = sample(777, N);
        xs.sort_unstable_by(f64::total_cmp);
        let n = N as f64;
        let d = xs
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let f = phi(x);
                (f - i as f64 / n).max((i + 1) as f64 / n - f)
            })
            .fold(0.0, f64::max);
        let bound = 1.949 / n.sqrt();
        assert!(d < bound, "KS distance {d} >= {bound}");
    }

    // Counts beyond +-t are binomial(N, p) with p = P(|X| > t); the bounds are 5
    // binomial standard deviations sqrt(N p (1-p)). The thresholds 2 and 3 fall in
    // the wedges of the upper layers, r = 3.654 is where the tail method takes over,
    // 4 is inside the tail. The sign split of each count is binomial(count, 1/2).
    #[test]
    fn tail_frequencies_match_the_normal() {
        let xs = sample(31_415, N);
        let n = N as f64;
        let r = ZIGGURAT.r();
        for t in [2.0, 3.0, r, 4.0] {
            let count = xs.iter().filter(|x| x.abs() > t).count() as f64;
            let p = two_sided_tail(t);
            let bound = 5.0 * (n * p * (1.0 - p)).sqrt();
            assert!(
                (count - n * p).abs() < bound,
                "beyond {t}: {count}, expected {} +- {bound}",
                n * p
            );
            let positive = xs.iter().filter(|&&x| x > t).count() as f64;
            let sign_bound = 5.0 * (count / 4.0).sqrt();
            assert!(
                (positive - count / 2.0).abs() < sign_bound,
                "beyond {t}: {positive} of {count} positive"
            );
        }
    }

    // The tail sampler alone: draws beyond r must follow P(X > x | X > r) =
    // erfc(x/sqrt2) / erfc(r/sqrt2). KS bound at significance 0.001 as above.
    #[test]
    fn tail_method_follows_the_conditional_normal_tail() {
        let z = &*ZIGGURAT;
        let r = z.r();
        let mut fallback = Xoshiro256pp::from_seed(5);
        let m = 100_000;
        let mut ts: Vec<f64> = (0..m).map(|_| z.tail(false, &mut fallback)).collect();
        assert!(ts.iter().all(|&t| t > r));
        ts.sort_unstable_by(f64::total_cmp);
        let tail_r = libm::erfc(r / std::f64::consts::SQRT_2);
        let mf = m as f64;
        let d = ts
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let f = 1.0 - libm::erfc(t / std::f64::consts::SQRT_2) / tail_r;
                (f - i as f64 / mf).max((i + 1) as f64 / mf - f)
            })
            .fold(0.0, f64::max);
        let bound = 1.949 / mf.sqrt();
        assert!(d < bound, "tail KS distance {d} >= {bound}");
        assert!(z.tail(true, &mut fallback) < -r);
    }

    /// Sample correlation of `a` and `b` (both known to have mean 0, variance 1).
    fn correlation<'a>(pairs: impl Iterator<Item = (&'a f64, &'a f64)>) -> (f64, usize) {
        let (mut sum, mut count) = (0.0, 0);
        for (a, b) in pairs {
            sum += a * b;
            count += 1;
        }
        (sum / count as f64, count)
    }

    // For independent standard normals, the mean of x_t x_{t+k} over M pairs has
    // standard deviation 1/sqrt(M); the bound is 5 of those. Lags 1..8 cover
    // neighbouring streams and each stream against itself (lag 4, 8); 255, 256
    // and 257 cross block boundaries. The squares test (x_t^2 - 1)(x_{t+1}^2 - 1),
    // standard deviation sqrt(2 * 2 / M), catches dependence in magnitude alone.
    #[test]
    fn autocorrelations_are_near_zero() {
        let xs = sample(2_718, N);
        for lag in [1, 2, 3, 4, 5, 6, 7, 8, 255, 256, 257] {
            let (rho, m) = correlation(xs.iter().zip(&xs[lag..]));
            let bound = 5.0 / (m as f64).sqrt();
            assert!(rho.abs() < bound, "lag {lag}: {rho} vs +-{bound}");
        }
        let sq: Vec<f64> = xs.iter().map(|x| x * x - 1.0).collect();
        let (rho, m) = correlation(sq.iter().zip(&sq[1..]));
        let bound = 5.0 * (4.0 / m as f64).sqrt();
        assert!(rho.abs() < bound, "lag-1 of squares: {rho} vs +-{bound}");
    }

    // The streams are interleaved: position p of a block comes from stream p mod 4.
    // Each pair of streams (j, k) is correlated at the same step and at j's next
    // step, over N/4 steps; 5-sigma bound 5/sqrt(N/4).
    #[test]
    fn interleaved_streams_are_uncorrelated() {
        let xs = sample(1_618, N);
        let steps = N / LANES;
        for j in 0..LANES {
            for k in 0..LANES {
                for ahead in [0usize, 1] {
                    if j == k && ahead == 0 {
                        continue;
                    }
                    let a = xs.iter().skip(j).step_by(LANES);
                    let b = xs.iter().skip(k + ahead * LANES).step_by(LANES);
                    let (rho, m) = correlation(a.zip(b));
                    assert!(m >= steps - 1);
                    let bound = 5.0 / (m as f64).sqrt();
                    assert!(
                        rho.abs() < bound,
                        "streams {j},{k} (+{ahead} step): {rho} vs +-{bound}"
                    );
                }
            }
        }
    }

    fn white(seed: u64, n: usize) -> Vec<f64> {
        let mut out = vec![0.0; n];
        Noise::new(seed).fill_white(&mut out);
        out
    }

    #[test]
    fn white_drive_is_deterministic_and_consumption_independent() {
        let all = white(5, 3 * BLOCK + 17);
        assert_eq!(bits(&all), bits(&white(5, 3 * BLOCK + 17)));
        assert_ne!(bits(&all[..64]), bits(&white(6, 64)));
        // Any split into calls, interleaved with Gaussian draws, gives the same stream.
        let mut noise = Noise::new(5);
        let mut got = Vec::new();
        for len in [1, 7, BLOCK - 8, 2 * BLOCK + 3, 14] {
            let mut part = vec![0.0; len];
            noise.fill_white(&mut part);
            got.extend(part);
            noise.normal();
        }
        assert_eq!(bits(&got), bits(&all));
    }

    #[test]
    fn white_drive_is_uniform_with_unit_variance() {
        let xs = white(21, N);
        let n = N as f64;
        let lim = 3f64.sqrt();
        assert!(xs.iter().all(|x| x.abs() < lim));
        // Uniform on (-√3, √3): mean 0 (σ_mean = 1/√n), variance 1 (σ = √(0.8/n)).
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| x * x).sum::<f64>() / n;
        assert!(mean.abs() < 5.0 / n.sqrt(), "mean {mean}");
        assert!((var - 1.0).abs() < 5.0 * (0.8 / n).sqrt(), "variance {var}");
        // Kolmogorov–Smirnov against the uniform CDF; 1.95/√n is the 0.001 level.
        let mut sorted = xs.clone();
        sorted.sort_by(f64::total_cmp);
        let d = sorted
            .iter()
            .enumerate()
            .map(|(i, x)| {
                let cdf = (x + lim) / (2.0 * lim);
                (cdf - i as f64 / n)
                    .abs()
                    .max((cdf - (i + 1) as f64 / n).abs())
            })
            .fold(0.0, f64::max);
        assert!(d < 1.95 / n.sqrt(), "KS distance {d}");
    }

    #[test]
    fn white_drive_is_uncorrelated_in_time_and_with_the_gaussians() {
        let mut noise = Noise::new(8);
        let mut w = vec![0.0; N / 4];
        let mut g = vec![0.0; N / 4];
        noise.fill_white(&mut w);
        noise.fill_normal(&mut g);
        let bound = |m: usize| 5.0 / (m as f64).sqrt();
        // Neighbours share a generator word (lag 1) or a lane step (lags up to 8).
        for lag in 1..=9 {
            let (rho, m) = correlation(w.iter().zip(&w[lag..]));
            assert!(rho.abs() < bound(m), "white lag {lag}: {rho}");
        }
        let (rho, m) = correlation(w.iter().zip(&g));
        assert!(rho.abs() < bound(m), "white vs Gaussian: {rho}");
    }
}
