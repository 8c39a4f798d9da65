//! Prophesee EVT 3.0: 16-bit little-endian stateful words (firmware-notes/prophesee-evt3.md).
//!
//! Time reconstruction follows Prophesee's reference decoder (OpenEB's standalone EVT 3.0
//! decoder), because the published reference decodes of real files were made with it:
//! * words before the first TIME_HIGH are skipped entirely (state words included);
//! * TIME_HIGH sets the time to `high << 12` (the low part restarts at 0);
//! * a TIME_HIGH that is lower than the previous one by at least `0xFFF000 − 10·4096` µs is a
//!   24-bit wrap (16.78 s); smaller backward steps are taken as they are (they are bit errors in
//!   the camera's stream, and repairing them would disagree with the reference).

use std::hint::select_unpredictable;
use std::mem::{MaybeUninit, offset_of, size_of};

use events::{Event, EventBatch, Polarity, SensorTime, TriggerEvent};

use crate::Decoder;

/// Word types (bits 15..12).
mod ty {
    pub const ADDR_Y: u16 = 0x0;
    pub const EM_ADDR_Y: u16 = 0x1;
    pub const ADDR_X: u16 = 0x2;
    pub const VECT_BASE_X: u16 = 0x3;
    pub const VECT_12: u16 = 0x4;
    pub const VECT_8: u16 = 0x5;
    pub const TIME_LOW: u16 = 0x6;
    pub const TIME_HIGH: u16 = 0x8;
    pub const EXT_TRIGGER: u16 = 0xA;
}

/// 2^24 µs: the span of TIME_HIGH + TIME_LOW.
pub const TIME_LOOP_US: i64 = 1 << 24;
/// Largest time base a TIME_HIGH word can encode.
const MAX_TIME_BASE_US: i64 = ((1 << 12) - 1) << 12;
/// A backward TIME_HIGH step this large (or larger) is a wrap, not a bit error (OpenEB's rule).
const LOOP_THRESHOLD_US: i64 = MAX_TIME_BASE_US - (10 << 12);
/// Most events one word can emit (VECT_12).
const MAX_EVENTS_PER_WORD: usize = 12;

// The hot loop writes an event as two 64-bit words: `t`, then x | y << 16 | polarity << 32 in
// little-endian byte order (the padding after `polarity` gets zeros). That is `Event`'s layout,
// checked here so that a change to it fails the build instead of the decode.
const _: () = assert!(
    size_of::<Event>() == 16
        && offset_of!(Event, t) == 0
        && offset_of!(Event, x) == 8
        && offset_of!(Event, y) == 10
        && offset_of!(Event, polarity) == 12
);

/// The second word of an event written by [`put`]: `x` in bits 0..16, `y` in 16..32, the
/// polarity bit (0 or 1) at bit 32.
#[inline(always)]
fn hi_word(x: u32, y: u32, polarity_bit: u32) -> u64 {
    x as u64 | (y as u64) << 16 | (polarity_bit as u64) << 32
}

/// Writes one event as two 64-bit stores (the field-by-field write is four).
///
/// # Safety
/// `slot` must be valid for a 16-byte write (one `Event` slot).
#[inline(always)]
unsafe fn put(slot: *mut MaybeUninit<Event>, t: i64, hi: u64) {
    let p = slot.cast::<u64>();
    // SAFETY: the caller gives a writable slot of 16 bytes, 8-aligned (`Event`'s size and
    // alignment, asserted above); the bytes written are a valid `Event`: `t` at offset 0, x and
    // y at 8 and 10, a polarity byte of 0 or 1 (`Off`/`On`, `repr(u8)`) at 12, padding at 13..16.
    unsafe {
        p.write(t as u64);
        p.add(1).write(hi.to_le());
    }
}

/// How the hot loop builds and writes events: [`Avx512`] where the CPU has AVX-512 (F), BMI2
/// and POPCNT, else [`Avx2`] where it has AVX2 (both checked at run time), else [`Portable`].
/// All give the same events.
trait Kernel {
    /// The second word of an ADDR_X event without its row: `x` (bits 0–10 of `w`) and the
    /// polarity bit (bit 11 of `w`) at bit 32.
    fn addr_x(w: u32) -> u64;

    /// Writes the events of one vector word at `o`: column `i` (0..12) is an event when bit `i`
    /// of `mask` is set, with second word `hi + i` (`hi` is the [`hi_word`] of column 0); the
    /// events kept are packed at `o` in column order. Returns how many there are.
    ///
    /// # Safety
    /// `o` must be valid for writes of [`MAX_EVENTS_PER_WORD`] slots (all may be written, the
    /// ones past the returned count with garbage), `mask < 1 << 12`, and `hi`'s x field plus 11
    /// must not carry out of bit 16.
    unsafe fn expand(o: *mut MaybeUninit<Event>, t: i64, hi: u64, mask: u32) -> usize;
}

/// The kernel for any CPU.
struct Portable;

impl Kernel for Portable {
    #[inline(always)]
    fn addr_x(w: u32) -> u64 {
        (w & 0x7FF) as u64 | ((w & 0x800) as u64) << 21
    }

    /// Slot `k` gets column `i` for every `i` in 0..12, and `k` moves on by bit `i` of `mask`:
    /// no branch per event and no loop whose length follows the mask.
    #[inline(always)]
    unsafe fn expand(o: *mut MaybeUninit<Event>, t: i64, hi: u64, mask: u32) -> usize {
        let mut k = 0usize;
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{__m128i, _mm_add_epi64, _mm_set_epi64x, _mm_storeu_si128};
            // One 16-byte store per slot (SSE2, part of every x86-64): the low lane is `t`,
            // the high lane the second word; little-endian, as the layout assertion requires.
            // SAFETY: SSE2 is always present on x86-64. `k <= i < 12`, so every store is inside
            // the 12 slots the caller gives (the unaligned store needs no alignment), and the
            // bytes written form a valid `Event` (see `put`).
            unsafe {
                let event = _mm_set_epi64x(hi as i64, t);
                let base = o.cast::<__m128i>();
                for i in 0..MAX_EVENTS_PER_WORD {
                    let v = _mm_add_epi64(event, _mm_set_epi64x(i as i64, 0));
                    _mm_storeu_si128(base.add(k), v);
                    k += ((mask >> i) & 1) as usize;
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        for i in 0..MAX_EVENTS_PER_WORD {
            // SAFETY: `k <= i < 12`: inside the 12 slots the caller gives.
            unsafe { put(o.add(k), t, hi + i as u64) };
            k += ((mask >> i) & 1) as usize;
        }
        k
    }
}

/// The AVX-512 kernel: ADDR_X's second word by one `pdep`, and a vector word's 12 candidate
/// events built in three 512-bit registers (4 events each), compressed to the set columns
/// (`vpcompressq` register to register, not the slow compress-to-memory form) and written with
/// three unaligned 64-byte stores, each starting where the previous group's kept events end.
#[cfg(target_arch = "x86_64")]
struct Avx512;

#[cfg(target_arch = "x86_64")]
impl Kernel for Avx512 {
    #[inline(always)]
    fn addr_x(w: u32) -> u64 {
        // SAFETY: only called from `Evt3Decoder::run_avx512`, whose caller checked BMI2.
        unsafe { std::arch::x86_64::_pdep_u64(w as u64, 0x1_0000_07FF) }
    }

    #[inline(always)]
    unsafe fn expand(o: *mut MaybeUninit<Event>, t: i64, hi: u64, mask: u32) -> usize {
        use std::arch::x86_64::{
            _mm512_add_epi64, _mm512_mask_set1_epi64, _mm512_maskz_compress_epi64,
            _mm512_set_epi64, _mm512_set1_epi64, _mm512_storeu_si512, _pdep_u32,
        };
        // SAFETY: only called from `Evt3Decoder::run_avx512`, whose caller checked AVX-512 F,
        // BMI2 and POPCNT. Group `g` (columns 4g..4g+4) is stored, 4 slots wide, at the number
        // of set bits of the columns below it (at most 4g), so every store ends within 12
        // slots of `o`: inside the 12 slots the caller gives. Lanes are (t, hi + column) pairs in
        // little-endian order, a valid `Event` each (see `put`); lanes past a group's count are
        // zeros (maskz), overwritten later or past the batch's length.
        unsafe {
            // Lanes: t, hi, t, hi, ...
            let ev = _mm512_mask_set1_epi64(_mm512_set1_epi64(t), 0xAA, hi as i64);
            let g0 = _mm512_add_epi64(ev, _mm512_set_epi64(3, 0, 2, 0, 1, 0, 0, 0));
            let g1 = _mm512_add_epi64(ev, _mm512_set_epi64(7, 0, 6, 0, 5, 0, 4, 0));
            let g2 = _mm512_add_epi64(ev, _mm512_set_epi64(11, 0, 10, 0, 9, 0, 8, 0));
            // Bit i of the mask selects lanes 2i and 2i + 1 (its event's two words).
            let m = _pdep_u32(mask, 0x55_5555);
            let m = m | m << 1;
            let p = o.cast::<u8>();
            let k0 = (mask & 0xF).count_ones() as usize;
            let k1 = (mask & 0xFF).count_ones() as usize;
            _mm512_storeu_si512(p.cast(), _mm512_maskz_compress_epi64(m as u8, g0));
            _mm512_storeu_si512(
                p.add(16 * k0).cast(),
                _mm512_maskz_compress_epi64((m >> 8) as u8, g1),
            );
            _mm512_storeu_si512(
                p.add(16 * k1).cast(),
                _mm512_maskz_compress_epi64((m >> 16) as u8, g2),
            );
            mask.count_ones() as usize
        }
    }
}

/// The hot loop's row word in an EM row (no CD events): bit 63, which no `y << 16` has.
const EM_ROW: u64 = 1 << 63;

/// Counts one dropped ADDR_X event unless the row is an EM row (out of line: rare).
#[cold]
#[inline(never)]
fn dropped(errors: u64, y_hi: u64) -> u64 {
    errors + (y_hi != EM_ROW) as u64
}

/// The AVX2 kernel: ADDR_X as on the portable path (no `pdep`: it is slow on the AMD CPUs
/// before Zen 3, which have AVX2), a vector word as three groups of 4 columns, each written
/// with two 32-byte stores (2 events each) whose lanes a 16-entry table of column offsets packs
/// to the group's set columns; 6 stores per word instead of 12.
#[cfg(target_arch = "x86_64")]
struct Avx2;

/// For each 4-bit group mask, the 64-bit lanes added to `(t, hi, t, hi, ...)`: 0 for `t`, the
/// column of the `j`-th set bit for the second word of event `j` (0 past the count).
#[cfg(target_arch = "x86_64")]
static GROUP_OFFSETS: [[i64; 8]; 16] = {
    let mut table = [[0i64; 8]; 16];
    let mut m = 0;
    while m < 16 {
        let (mut j, mut bit) = (0, 0);
        while bit < 4 {
            if m >> bit & 1 != 0 {
                table[m][2 * j + 1] = bit as i64;
                j += 1;
            }
            bit += 1;
        }
        m += 1;
    }
    table
};

#[cfg(target_arch = "x86_64")]
impl Kernel for Avx2 {
    #[inline(always)]
    fn addr_x(w: u32) -> u64 {
        Portable::addr_x(w)
    }

    #[inline(always)]
    unsafe fn expand(o: *mut MaybeUninit<Event>, t: i64, hi: u64, mask: u32) -> usize {
        use std::arch::x86_64::{
            __m256i, _mm256_add_epi64, _mm256_loadu_si256, _mm256_set_epi64x, _mm256_storeu_si256,
        };
        // SAFETY: only called from `Evt3Decoder::run_avx2`, whose caller checked AVX2. Group
        // `g` is stored, 4 slots wide, at the number of set bits of the columns below it (at
        // most 4g), so every store ends within 12 slots of `o`: inside the 12 slots the caller
        // gives. `GROUP_OFFSETS[m]` is 64 bytes, two unaligned loads. Lanes are (t, hi +
        // column) pairs in little-endian order, a valid `Event` each (see `put`); lanes past a
        // group's count are overwritten later or lie past the batch's length.
        unsafe {
            let ev = _mm256_set_epi64x(hi as i64, t, hi as i64, t);
            let mut k = 0usize;
            for g in 0..3u32 {
                let m = ((mask >> (4 * g)) & 0xF) as usize;
                let c = 4 * g as i64;
                let base = _mm256_add_epi64(ev, _mm256_set_epi64x(c, 0, c, 0));
                let off = GROUP_OFFSETS[m].as_ptr().cast::<__m256i>();
                let q = o.add(k).cast::<__m256i>();
                _mm256_storeu_si256(q, _mm256_add_epi64(base, _mm256_loadu_si256(off)));
                _mm256_storeu_si256(
                    q.add(1),
                    _mm256_add_epi64(base, _mm256_loadu_si256(off.add(1))),
                );
                // The set bits of the 4-bit `m`, one nibble per value.
                k += ((0x4332_3221_3221_2110u64 >> (4 * m)) & 0xF) as usize;
            }
            k
        }
    }
}

/// Whether this CPU runs the [`Avx2`] kernel (when it lacks AVX-512).
fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether this CPU runs the [`Avx512`] kernel.
fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("bmi2")
            && std::arch::is_x86_feature_detected!("popcnt")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Decodes EVT 3.0 words into events. Knows nothing about USB or files; state carries across
/// chunk boundaries, including an odd trailing byte.
#[derive(Clone, Debug)]
pub struct Evt3Decoder {
    width: u16,
    height: u16,
    /// Time base (TIME_HIGH part, wraps included) in µs; `None` until the first TIME_HIGH.
    time_base: Option<i64>,
    time: i64,
    /// Wraps added by our own recorder through `EventPacket.time_base` (see [`Evt3Encoder`]).
    offset_us: i64,
    y: u16,
    cd_row: bool,
    x_base: u16,
    polarity: Polarity,
    carry: Option<u8>,
    errors: u64,
    started: bool,
    /// The [`Avx512`] kernel (the CPU has it and it was not switched off).
    simd: bool,
    /// The [`Avx2`] kernel, when `simd` is off (the CPU has it and it was not switched off).
    avx2: bool,
}

impl Evt3Decoder {
    /// A decoder for a `width × height` sensor; CD events outside it are dropped and counted.
    /// Pass 0 for either to accept any coordinate.
    pub fn new(width: u16, height: u16) -> Evt3Decoder {
        Evt3Decoder {
            width,
            height,
            time_base: None,
            time: 0,
            offset_us: 0,
            y: 0,
            cd_row: true,
            x_base: 0,
            polarity: Polarity::Off,
            carry: None,
            errors: 0,
            started: false,
            simd: simd_available(),
            avx2: avx2_available(),
        }
    }

    /// The same decoder on the portable path only (no AVX-512 or AVX2 kernel, whatever the
    /// CPU): the events are the same; tests and the fuzz target compare the paths.
    pub fn portable(mut self) -> Evt3Decoder {
        (self.simd, self.avx2) = (false, false);
        self
    }

    /// The same decoder without the AVX-512 kernel: the AVX2 kernel where the CPU has AVX2,
    /// else the portable path (what a CPU without AVX-512 runs); the events are the same.
    pub fn without_avx512(mut self) -> Evt3Decoder {
        self.simd = false;
        self
    }

    /// Whether this decoder runs the AVX-512 kernel (x86-64 with AVX-512 F, BMI2 and POPCNT).
    pub fn uses_simd(&self) -> bool {
        self.simd
    }

    /// The kernel this decoder runs: `"AVX-512"`, `"AVX2"` or `"portable"`.
    pub fn kernel_name(&self) -> &'static str {
        match (self.simd, self.avx2) {
            (true, _) => "AVX-512",
            (false, true) => "AVX2",
            (false, false) => "portable",
        }
    }

    /// The current decoded time in µs, once a TIME_HIGH was seen.
    pub fn current_time(&self) -> Option<i64> {
        self.time_base.map(|_| self.time + self.offset_us)
    }

    /// Decodes `words`; the caller guarantees room for [`MAX_EVENTS_PER_WORD`] events per word
    /// (in the batch's capacity and in the vector's spare capacity).
    #[inline(always)]
    fn run(&mut self, mut words: &[[u8; 2]], out: &mut EventBatch) {
        if self.time_base.is_none() {
            // Words before the first TIME_HIGH are skipped, state words included.
            let Some(k) = words.iter().position(|p| p[1] >> 4 == ty::TIME_HIGH as u8) else {
                return;
            };
            let b = ((u16::from_le_bytes(words[k]) & 0xFFF) as i64) << 12;
            (self.time_base, self.time) = (Some(b), b);
            words = &words[k + 1..];
        }
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is only true when `simd_available` found the features.
            unsafe { self.run_avx512(words, out) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is only true when `avx2_available` found the feature.
            unsafe { self.run_avx2(words, out) };
            return;
        }
        self.run_with::<Portable>(words, out);
    }

    /// [`Evt3Decoder::run_with`] compiled with the [`Avx2`] kernel's feature.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&mut self, words: &[[u8; 2]], out: &mut EventBatch) {
        self.run_with::<Avx2>(words, out);
    }

    /// [`Evt3Decoder::run_with`] compiled with the [`Avx512`] kernel's features.
    ///
    /// # Safety
    /// The CPU must have AVX-512 F, BMI2 and POPCNT.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,bmi2,popcnt")]
    unsafe fn run_avx512(&mut self, words: &[[u8; 2]], out: &mut EventBatch) {
        self.run_with::<Avx512>(words, out);
    }

    /// The hot loop, after the first TIME_HIGH. It keeps the whole state in locals (registers).
    /// ADDR_Y and ADDR_X words, most of every real stream, share one branch-free path: the
    /// ADDR_X event is written into the next free slot for both, the output pointer moves on
    /// only for an ADDR_X in a CD row inside the sensor (`x < x_lim`: the row's limit is the
    /// sensor width for such a row, 0 otherwise), and the row state takes the ADDR_Y's values
    /// by selects. Against the `match` of every word before (BENCHMARKS, formats, run 7): 1.5–2
    /// times as fast on the EVK3 file, whose ADDR_X runs of any length each ended in a
    /// mispredicted jump; on the EVK4 file, which alternates ADDR_Y and ADDR_X one to one
    /// (predictably), as fast with the AVX-512 kernel, up to 10 % slower on the portable path
    /// (about 33 instructions for either word, against 23 and 30 with the jump). The other
    /// words go through a `match`; vector words write their events through the kernel. No
    /// slot write is bounds-checked: each word emits at most 12 events and `spare` has 12
    /// slots per word. A fully branch-free loop (all types selected by masks) needed about
    /// three times the instructions per word and was slower on the real files. Triggers and
    /// vectors in EM rows or reaching past the sensor go out of line.
    #[inline(always)]
    fn run_with<K: Kernel>(&mut self, words: &[[u8; 2]], out: &mut EventBatch) {
        let lim = self.limits();
        // The whole time in one register: the offset and the loops are multiples of 2^24 µs and
        // the TIME_HIGH part a multiple of 2^12, so TIME_LOW and TIME_HIGH words replace bit
        // fields of it (a TIME_HIGH wrap adds one loop).
        let mut t = self.offset_us + self.time;
        // The row, already in place for the second word of an event (`y << 16`, see
        // `hi_word`), or `EM_ROW` in an EM row.
        let mut y_hi = if self.cd_row {
            hi_word(0, self.y as u32, 0)
        } else {
            EM_ROW
        };
        let mut x_lim = lim.row(self.cd_row, self.y as u32);
        // The vector base and polarity as a second word: x_base | polarity << 32.
        let mut v_hi = hi_word(self.x_base as u32, 0, self.polarity.bit() as u32);
        let mut errors = 0u64;
        let len0 = out.events.len();
        let spare = &mut out.events.spare_capacity_mut()[..words.len() * MAX_EVENTS_PER_WORD];
        let base = spare.as_mut_ptr();
        // The next free slot. Every word moves it on by at most 12, so before word `j` (from
        // 0) it is at most 12 j slots past `base`, and the word's up to 12 slots are inside
        // `spare` (12 words.len() slots).
        let mut o = base;
        for &pair in words {
            let w = u16::from_le_bytes(pair) as u32;
            let x = w & 0x7FF;
            if w & 0xD000 == 0 {
                // ADDR_Y (type 0) or ADDR_X (type 2), the words of most real streams, mixed in
                // runs of any length: handled together without a branch between them (a
                // jump per word mispredicts at the end of every ADDR_X run).
                let is_x = w & 0x2000 != 0;
                // ADDR_X's event, x | y << 16 | polarity bit (w's bit 11) << 32; written for
                // ADDR_Y too, and then not kept.
                // SAFETY: `o` has 12 slots of `spare` left (see above).
                unsafe { put(o, t, y_hi | K::addr_x(w)) };
                let keep = is_x & (x < x_lim);
                // SAFETY: moves on by at most one slot of the 12.
                o = unsafe { o.add(keep as usize) };
                if is_x & !keep {
                    // A dropped ADDR_X (rare): a call, so that the counter stays out of the
                    // loop's registers and no add per word chains through memory.
                    errors = dropped(errors, y_hi);
                }
                // ADDR_Y: the new row, by selects, not branches.
                let row_lim = select_unpredictable(x < lim.h, lim.w, 0);
                y_hi = select_unpredictable(is_x, y_hi, hi_word(0, x, 0));
                x_lim = select_unpredictable(is_x, x_lim, row_lim);
                continue;
            }
            let v = (w & 0xFFF) as i64;
            match (w >> 12) as u16 {
                ty::TIME_LOW => t = (t & !0xFFF) | v,
                ty::TIME_HIGH => {
                    let high = v << 12;
                    let wrap = (((t & (TIME_LOOP_US - 1) & !0xFFF) - high >= LOOP_THRESHOLD_US)
                        as i64)
                        << 24;
                    t = (t & !(TIME_LOOP_US - 1)) + high + wrap;
                }
                ty::EM_ADDR_Y => (y_hi, x_lim) = (EM_ROW, 0),
                ty::VECT_BASE_X => v_hi = K::addr_x(w),
                kind @ (ty::VECT_12 | ty::VECT_8) => {
                    let span = if kind == ty::VECT_12 { 12 } else { 8 };
                    let mask = w & ((1 << span) - 1);
                    // Columns up to 2^16 here (the decoder for any coordinate).
                    if (v_hi & 0xFFFF) as u32 + span <= x_lim.min(1 << 16) {
                        // A kept column has x = x_base + i < x_base + span <= 2^16, so adding
                        // i to the word never carries out of the x field.
                        // SAFETY: `o` has 12 slots of `spare` left (see above); `mask < 2^12`.
                        let k = unsafe { K::expand(o, t, y_hi | v_hi, mask) };
                        // SAFETY: `k <= 12`, the slots written.
                        o = unsafe { o.add(k) };
                        // x_base + span <= 2^16; a carry into bit 16 is the u16 wrap to 0.
                        v_hi = (v_hi + span as u64) & !0x1_0000;
                    } else {
                        // SAFETY: `o` is inside `spare`, at or after `base` (see above).
                        let n = unsafe { o.offset_from(base) } as usize;
                        let st = VecState {
                            x_base: v_hi as u16,
                            polarity: Polarity::from_bit((v_hi >> 32) as u32),
                            errors,
                        };
                        let (n, st) = Self::rare_vector(w, t, y_hi, lim, n, spare, st);
                        v_hi = (v_hi & !0xFFFF) | st.x_base as u64;
                        errors = st.errors;
                        // SAFETY: `rare_vector` returns `n` moved on by at most 12 (the events
                        // of one word), so inside `spare` (see above).
                        o = unsafe { base.add(n) };
                    }
                }
                ty::EXT_TRIGGER => Self::trigger(w, t, &mut out.triggers),
                _ => {}
            }
        }
        // SAFETY: `o` is inside `spare` (see above), at or after `base`.
        let n = unsafe { o.offset_from(base) } as usize;
        // SAFETY: the first `n` slots of the spare capacity were written above (each slot below
        // `o` was written before `o` moved past it), and `n <= spare.len()`.
        unsafe { out.events.set_len(len0 + n) };
        let time = t - self.offset_us;
        self.time_base = Some(time & !0xFFF);
        self.time = time;
        (self.y, self.cd_row) = ((y_hi >> 16) as u16, y_hi != EM_ROW);
        self.x_base = v_hi as u16;
        self.polarity = Polarity::from_bit((v_hi >> 32) as u32);
        self.errors += errors;
    }

    /// An EXT_TRIGGER word (out of line: rare, and a `Vec` push in the loop costs registers).
    #[inline(never)]
    fn trigger(w: u32, t: i64, triggers: &mut Vec<TriggerEvent>) {
        triggers.push(TriggerEvent {
            t,
            channel: ((w >> 8) & 0xF) as u8,
            rising: w & 1 != 0,
        });
    }

    /// The sensor bounds of the hot loop.
    fn limits(&self) -> Limits {
        let any = |d: u16| if d == 0 { u32::MAX } else { d as u32 };
        Limits {
            w: any(self.width),
            h: any(self.height),
        }
    }

    /// A VECT_12 or VECT_8 word in an EM row, in a row outside the sensor or with columns past
    /// it, with the per-event bounds checks the hot loop leaves out (kept out of line). Returns
    /// the slot index moved on by the events kept, and the state moved on by the word.
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn rare_vector(
        w: u32,
        t: i64,
        y_hi: u64,
        lim: Limits,
        mut n: usize,
        spare: &mut [MaybeUninit<Event>],
        mut st: VecState,
    ) -> (usize, VecState) {
        let y = (y_hi >> 16) as u32 & 0xFFFF;
        let (mask, span) = if w >> 12 == ty::VECT_12 as u32 {
            (w & 0xFFF, 12u16)
        } else {
            (w & 0xFF, 8u16)
        };
        if y_hi != EM_ROW {
            // Every column of the word is written; the slot index moves on by the column's
            // valid bit (no branch per event).
            let (yy, x_base, polarity) = (y as u16, st.x_base, st.polarity);
            let slots = &mut spare[n..n + span as usize];
            let mut k = 0usize;
            for i in 0..span {
                let x = x_base.wrapping_add(i);
                let bit = (mask >> i) & 1 != 0;
                let inside = (x as u32) < lim.w && y < lim.h;
                slots[k].write(Event {
                    t,
                    x,
                    y: yy,
                    polarity,
                });
                k += (bit & inside) as usize;
                st.errors += (bit & !inside) as u64;
            }
            n += k;
        }
        st.x_base = st.x_base.wrapping_add(span);
        (n, st)
    }
}

/// Sensor bounds for the hot loop (`u32::MAX` accepts any coordinate).
#[derive(Clone, Copy, Debug)]
struct Limits {
    w: u32,
    h: u32,
}

impl Limits {
    /// The hot loop's `x_lim` for a row: the width for a CD row inside the sensor, 0 (nothing
    /// kept in the loop) otherwise.
    #[inline(always)]
    fn row(self, cd_row: bool, y: u32) -> u32 {
        if cd_row && y < self.h { self.w } else { 0 }
    }
}

/// The state the out-of-line vector path reads and moves on.
#[derive(Clone, Copy, Debug)]
struct VecState {
    x_base: u16,
    polarity: Polarity,
    errors: u64,
}

impl Decoder for Evt3Decoder {
    fn begin_packet(&mut self, time_base_ns: u64) {
        // Only the first packet's time base counts: it restores the whole wraps that our
        // recorder removed from the 24-bit time. metavision_driver writes 0.
        if !self.started {
            self.started = true;
            self.offset_us = crate::whole_loops_us(time_base_ns, TIME_LOOP_US);
        }
    }

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        // Room is checked once per block of words (each word emits at most 12 events), not per
        // word; the block shrinks as the batch fills, and decoding stops with less than one
        // word's worth of room left.
        self.started = true;
        let room = |out: &EventBatch| {
            let cap = out.capacity().min(out.events.capacity());
            cap.saturating_sub(out.events.len()) / MAX_EVENTS_PER_WORD
        };
        let mut pos = 0;
        if let Some(lo) = self.carry {
            let Some(&hi) = bytes.first() else { return 0 };
            if room(out) == 0 {
                return 0;
            }
            self.carry = None;
            self.run(&[[lo, hi]], out);
            pos = 1;
        }
        let (words, rest) = bytes[pos..].as_chunks::<2>();
        let mut i = 0;
        while i < words.len() {
            let block = room(out).min(words.len() - i);
            if block == 0 {
                self.finish(out);
                return pos + 2 * i;
            }
            self.run(&words[i..i + block], out);
            i += block;
        }
        if let [last] = rest {
            self.carry = Some(*last);
        }
        self.finish(out);
        bytes.len()
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

impl Evt3Decoder {
    fn finish(&self, out: &mut EventBatch) {
        if let Some(t) = self.current_time() {
            out.advance_watermark(SensorTime(t));
        }
    }
}

/// Encodes time-sorted events into EVT 3.0 words that any EVT 3.0 decoder (ours, OpenEB,
/// event_camera_codecs) decodes back to the same events.
///
/// Rules: a TIME_HIGH word is written for every 4096 µs step of time (as the cameras do), so
/// wraps are always detectable; TIME_LOW when the low bits change; ADDR_Y when the row changes;
/// runs of same-polarity events of one row and time within 12 columns go into vector words.
/// Events must be in non-decreasing time order: an event earlier than the previous one is
/// written at the previous time and counted in [`Evt3Encoder::clamped`].
#[derive(Clone, Debug, Default)]
pub struct Evt3Encoder {
    time: Option<i64>,
    y: Option<u16>,
    origin_us: i64,
    clamped: u64,
}

impl Evt3Encoder {
    /// A new encoder; the first event written fixes the origin of the 24-bit clock.
    pub fn new() -> Evt3Encoder {
        Evt3Encoder::default()
    }

    /// The whole 2^24-µs loops removed from the times written (put it into
    /// `EventPacket.time_base`, in ns, so that our reader restores absolute times).
    pub fn time_base_ns(&self) -> u64 {
        (self.origin_us.max(0) as u64) * 1000
    }

    /// Events written earlier than their predecessor (moved forward to keep the stream valid).
    pub fn clamped(&self) -> u64 {
        self.clamped
    }

    #[inline(always)]
    fn push(out: &mut Vec<u8>, w: u16) {
        out.extend_from_slice(&w.to_le_bytes());
    }

    /// Brings the stream's time to `t` (µs, absolute), writing TIME_HIGH steps and TIME_LOW.
    #[inline]
    fn set_time(&mut self, t: i64, out: &mut Vec<u8>) -> i64 {
        let t = match self.time {
            None => {
                self.origin_us = t - t.rem_euclid(TIME_LOOP_US);
                let rel = t - self.origin_us;
                Self::push(out, (ty::TIME_HIGH << 12) | ((rel >> 12) & 0xFFF) as u16);
                Self::push(out, (ty::TIME_LOW << 12) | (rel & 0xFFF) as u16);
                self.time = Some(t);
                return t;
            }
            Some(prev) if t < prev => {
                self.clamped += 1;
                prev
            }
            Some(_) => t,
        };
        let prev = self.time.unwrap_or(t);
        if prev == t {
            return t;
        }
        let (prev_high, high) = ((prev - self.origin_us) >> 12, (t - self.origin_us) >> 12);
        for h in prev_high + 1..=high {
            Self::push(out, (ty::TIME_HIGH << 12) | (h & 0xFFF) as u16);
        }
        let rel = t - self.origin_us;
        if high != prev_high || (rel & 0xFFF) != ((prev - self.origin_us) & 0xFFF) {
            Self::push(out, (ty::TIME_LOW << 12) | (rel & 0xFFF) as u16);
        }
        self.time = Some(t);
        t
    }

    /// Appends the words for `events` (time-sorted) to `out`.
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) {
        // At most TIME_LOW + ADDR_Y + ADDR_X per event, plus TIME_HIGH steps (reserved as met).
        out.reserve(6 * events.len() + 8);
        let mut i = 0;
        while i < events.len() {
            let e = events[i];
            let t = self.set_time(e.t, out);
            if self.y != Some(e.y) {
                Self::push(out, (ty::ADDR_Y << 12) | (e.y & 0x7FF));
                self.y = Some(e.y);
            }
            // Gather the run of events at this time, row and polarity with x within 12 of e.x
            // and increasing: a vector word needs at least three of them to pay off.
            let (mask, mut j) = Self::gather(events, i + 1, t, e, e.x, 1);
            // Each gathered event set its own bit, so j − i counts them (cheaper than a popcount
            // on the baseline x86-64 target).
            if j - i >= 3 && e.x as u32 + 12 <= 0x7FF {
                let pol = (e.polarity.bit() as u16) << 11;
                Self::push(out, (ty::VECT_BASE_X << 12) | pol | (e.x & 0x7FF));
                Self::push(out, (ty::VECT_12 << 12) | mask as u16);
                // The base moves on by 12 after each VECT_12: continue the run in further
                // words while the next 12 columns hold events of the same row, time and sign.
                let mut base = e.x + 12;
                let mut last_x = events[j - 1].x;
                while j < events.len() && base as u32 + 12 <= 0x7FF {
                    let f = events[j];
                    if f.t > t
                        || f.y != e.y
                        || f.polarity != e.polarity
                        || f.x < base
                        || f.x <= last_x
                    {
                        break;
                    }
                    let (m, k) = Self::gather(events, j, t, e, base, 0);
                    if m == 0 {
                        break;
                    }
                    Self::push(out, (ty::VECT_12 << 12) | m as u16);
                    last_x = events[k - 1].x;
                    j = k;
                    base += 12;
                }
                for f in &events[i + 1..j] {
                    if f.t < t {
                        self.clamped += 1;
                    }
                }
                i = j;
            } else {
                let pol = (e.polarity.bit() as u16) << 11;
                Self::push(out, (ty::ADDR_X << 12) | pol | (e.x & 0x7FF));
                i += 1;
            }
        }
    }

    /// Collects, from `events[j..]`, the run at time `t` (or earlier, then clamped) with `e`'s
    /// row and polarity and strictly increasing x in `[base, base + 12)`, starting from `mask`
    /// (bit 0 set when `e` itself is at `base`). Returns the mask and the end of the run.
    #[inline(always)]
    fn gather(
        events: &[Event],
        mut j: usize,
        t: i64,
        e: Event,
        base: u16,
        mut mask: u32,
    ) -> (u32, usize) {
        let mut last: i32 = if mask & 1 != 0 { 0 } else { -1 };
        while j < events.len() {
            let f = events[j];
            if f.t > t || f.y != e.y || f.polarity != e.polarity || f.x < base {
                break;
            }
            let d = (f.x - base) as i32;
            if d >= 12 || d <= last {
                break;
            }
            mask |= 1 << d;
            last = d;
            j += 1;
        }
        (mask, j)
    }

    /// Appends an external-trigger word at time `t` (µs).
    pub fn encode_trigger(&mut self, trigger: &TriggerEvent, out: &mut Vec<u8>) {
        self.set_time(trigger.t, out);
        let w = (ty::EXT_TRIGGER << 12)
            | (((trigger.channel & 0xF) as u16) << 8)
            | trigger.rising as u16;
        Self::push(out, w);
    }

    /// Advances the stream's time to `t` without events (so a decoder's watermark moves on).
    pub fn advance_to(&mut self, t: i64, out: &mut Vec<u8>) {
        if self.time.is_some_and(|prev| t > prev) {
            self.set_time(t, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    fn decode_all(bytes: &[u8]) -> (Vec<Event>, Vec<TriggerEvent>) {
        let mut d = Evt3Decoder::new(0, 0);
        let mut b = EventBatch::with_capacity(CameraId::Left, 1 << 16);
        let n = d.decode(bytes, &mut b);
        assert_eq!(n, bytes.len());
        (b.events, b.triggers)
    }

    #[test]
    fn spec_vector_a() {
        let bytes = [
            0x23, 0x81, 0x56, 0x64, 0x10, 0x00, 0x05, 0x28, 0x64, 0x30, 0x03, 0x40, 0x00, 0x48,
            0x81, 0x50, 0x57, 0x64, 0x01, 0xA1,
        ];
        let (ev, tr) = decode_all(&bytes);
        let t = 1_193_046;
        let want = vec![
            Event::new(t, 5, 16, Polarity::On),
            Event::new(t, 100, 16, Polarity::Off),
            Event::new(t, 101, 16, Polarity::Off),
            Event::new(t, 123, 16, Polarity::Off),
            Event::new(t, 124, 16, Polarity::Off),
            Event::new(t, 131, 16, Polarity::Off),
        ];
        assert_eq!(ev, want);
        assert_eq!(
            tr,
            vec![TriggerEvent {
                t: 1_193_047,
                channel: 1,
                rising: true
            }]
        );
    }

    #[test]
    fn spec_vector_b_wrap() {
        let bytes = [
            0xFF, 0x8F, 0xFF, 0x6F, 0x01, 0x00, 0x02, 0x20, 0x00, 0x80, 0x01, 0x60, 0x03, 0x20,
        ];
        let (ev, _) = decode_all(&bytes);
        assert_eq!(
            ev,
            vec![
                Event::new(16_777_215, 2, 1, Polarity::Off),
                Event::new(16_777_217, 3, 1, Polarity::Off)
            ]
        );
    }

    #[test]
    fn spec_vector_c_leading_garbage_dropped() {
        let bytes = [0x05, 0x28, 0x23, 0x81, 0x10, 0x00, 0x05, 0x28];
        let (ev, _) = decode_all(&bytes);
        assert_eq!(ev, vec![Event::new(0x123000, 5, 16, Polarity::On)]);
    }

    #[test]
    fn every_chunking_gives_the_same_events() {
        let bytes = [
            0x23, 0x81, 0x56, 0x64, 0x10, 0x00, 0x05, 0x28, 0x64, 0x30, 0x03, 0x40, 0x00, 0x48,
            0x81, 0x50, 0x57, 0x64, 0x01, 0xA1,
        ];
        let whole = decode_all(&bytes);
        for split in 0..bytes.len() {
            let mut d = Evt3Decoder::new(0, 0);
            let mut b = EventBatch::with_capacity(CameraId::Left, 64);
            assert_eq!(d.decode(&bytes[..split], &mut b), split);
            assert_eq!(d.decode(&bytes[split..], &mut b), bytes.len() - split);
            assert_eq!((b.events, b.triggers), whole, "split at {split}");
        }
    }

    #[test]
    fn stops_before_overfilling_and_resumes() {
        let mut enc = Evt3Encoder::new();
        let evs: Vec<Event> = (0..100)
            .map(|i| Event::new(1000 + i / 3, (i % 40) as u16, 7, Polarity::On))
            .collect();
        let mut bytes = Vec::new();
        enc.encode(&evs, &mut bytes);
        let mut d = Evt3Decoder::new(640, 480);
        let mut got = Vec::new();
        let mut b = EventBatch::with_capacity(CameraId::Left, 16);
        let mut rest = &bytes[..];
        while !rest.is_empty() {
            b.clear();
            let n = d.decode(rest, &mut b);
            assert!(b.events.len() <= 16);
            got.extend_from_slice(&b.events);
            rest = &rest[n..];
        }
        assert_eq!(got, evs);
    }

    #[test]
    fn out_of_bounds_events_are_counted() {
        let mut enc = Evt3Encoder::new();
        let mut bytes = Vec::new();
        enc.encode(
            &[
                Event::new(5, 10, 10, Polarity::On),
                Event::new(6, 700, 10, Polarity::On),
            ],
            &mut bytes,
        );
        let mut d = Evt3Decoder::new(640, 480);
        let mut b = EventBatch::with_capacity(CameraId::Left, 16);
        d.decode(&bytes, &mut b);
        assert_eq!(b.events.len(), 1);
        assert_eq!(d.errors(), 1);
    }

    /// The plain per-word decoder (the rules of the module doc, one `match` per word, state in
    /// fields) that the optimised loop must equal on any words.
    fn reference(words: &[u16], width: u32, height: u32) -> (Vec<Event>, Vec<TriggerEvent>, u64) {
        let (mut ev, mut tr, mut errors) = (Vec::new(), Vec::new(), 0);
        let (mut base, mut time): (Option<i64>, i64) = (None, 0);
        let (mut y, mut cd, mut xb, mut pol) = (0u16, true, 0u16, Polarity::Off);
        let inside = |x: u16, y: u16| (x as u32) < width && (y as u32) < height;
        for &w in words {
            let kind = w >> 12;
            let Some(b) = base else {
                if kind == ty::TIME_HIGH {
                    base = Some(((w & 0xFFF) as i64) << 12);
                    time = base.unwrap_or(0);
                }
                continue;
            };
            match kind {
                ty::ADDR_Y => (y, cd) = (w & 0x7FF, true),
                ty::EM_ADDR_Y => cd = false,
                ty::ADDR_X if cd => {
                    let x = w & 0x7FF;
                    if inside(x, y) {
                        ev.push(Event::new(time, x, y, Polarity::from_bit(w & 0x800)));
                    } else {
                        errors += 1;
                    }
                }
                ty::VECT_BASE_X => (xb, pol) = (w & 0x7FF, Polarity::from_bit(w & 0x800)),
                ty::VECT_12 | ty::VECT_8 => {
                    let span = if kind == ty::VECT_12 { 12 } else { 8 };
                    for i in 0..span {
                        let x = xb.wrapping_add(i);
                        if cd && (w >> i) & 1 != 0 {
                            if inside(x, y) {
                                ev.push(Event::new(time, x, y, pol));
                            } else {
                                errors += 1;
                            }
                        }
                    }
                    xb = xb.wrapping_add(span);
                }
                ty::TIME_LOW => time = b + (w & 0xFFF) as i64,
                ty::TIME_HIGH => {
                    let mut nb =
                        (((w & 0xFFF) as i64) << 12) + b.div_euclid(TIME_LOOP_US) * TIME_LOOP_US;
                    if b > nb && b - nb >= LOOP_THRESHOLD_US {
                        nb += TIME_LOOP_US;
                    }
                    (base, time) = (Some(nb), nb);
                }
                ty::EXT_TRIGGER => tr.push(TriggerEvent {
                    t: time,
                    channel: ((w >> 8) & 0xF) as u8,
                    rising: w & 1 != 0,
                }),
                _ => {}
            }
        }
        (ev, tr, errors)
    }

    /// Decodes `bytes` cut into `chunk`-byte pieces, each decoded into batches of `cap` events
    /// (so decoding also stops and resumes inside pieces), with `d`.
    fn decode_pieces(
        mut d: Evt3Decoder,
        bytes: &[u8],
        chunk: usize,
        cap: usize,
    ) -> (Vec<Event>, Vec<TriggerEvent>, u64) {
        let mut b = EventBatch::with_capacity(CameraId::Left, cap);
        let (mut got, mut trig) = (Vec::new(), Vec::new());
        for piece in bytes.chunks(chunk) {
            let mut rest = piece;
            while !rest.is_empty() {
                b.clear();
                let n = d.decode(rest, &mut b);
                assert!(b.events.len() <= cap);
                got.extend_from_slice(&b.events);
                trig.extend_from_slice(&b.triggers);
                rest = &rest[n..];
            }
        }
        (got, trig, d.errors())
    }

    /// The sensor sizes the properties run: 0 × 0 accepts any coordinate (vector bases run up
    /// to 2^16 and wrap).
    const DIMS: [(u16, u16); 3] = [(640, 480), (2048, 2048), (0, 0)];

    fn limit(d: u16) -> u32 {
        if d == 0 { u32::MAX } else { d as u32 }
    }

    #[test]
    fn the_simd_kernels_are_used_where_the_cpu_has_them() {
        let d = Evt3Decoder::new(640, 480);
        assert_eq!(d.uses_simd(), simd_available());
        let want = match (simd_available(), avx2_available()) {
            (true, _) => "AVX-512",
            (false, true) => "AVX2",
            (false, false) => "portable",
        };
        assert_eq!(d.kernel_name(), want);
        let no512 = d.clone().without_avx512();
        assert!(!no512.uses_simd());
        let want = if avx2_available() { "AVX2" } else { "portable" };
        assert_eq!(no512.kernel_name(), want);
        assert_eq!(d.portable().kernel_name(), "portable");
        if !simd_available() || !avx2_available() {
            eprintln!(
                "this CPU lacks AVX-512 F/BMI2/POPCNT or AVX2: those kernels are not exercised \
                 here (AVX-512: {}, AVX2: {}); the properties below check the others",
                simd_available(),
                avx2_available()
            );
        }
    }

    /// The decoders whose events must agree: the default (the AVX-512 kernel where the CPU has
    /// it), without AVX-512 (the AVX2 kernel where the CPU has it), and the portable path.
    fn every_path(w: u16, h: u16) -> [Evt3Decoder; 3] {
        let d = Evt3Decoder::new(w, h);
        [d.clone(), d.clone().without_avx512(), d.portable()]
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 256, ..Default::default() })]
        /// Any words, any chunking, any batch size: the same events, triggers and error count as
        /// the reference, on every path (AVX-512 and AVX2 kernels where the CPU has them, the
        /// portable one). Word types are drawn evenly so that vectors, EM rows, wraps and
        /// out-of-sensor coordinates all occur.
        #[test]
        fn equals_the_reference_decoder(
            words in proptest::collection::vec(proptest::prelude::any::<u16>(), 0..3000),
            chunk in 1usize..900,
            cap in 12usize..300,
            dims in 0usize..3,
        ) {
            let (w, h) = DIMS[dims];
            let want = reference(&words, limit(w), limit(h));
            let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
            for d in every_path(w, h) {
                let kernel = d.kernel_name();
                let got = decode_pieces(d, &bytes, chunk, cap);
                proptest::prop_assert_eq!(&got, &want, "kernel: {}", kernel);
            }
        }

        /// Streams dense in vector words (runs of VECT_12 and VECT_8 with random masks after
        /// VECT_BASE_X, bases near and past the sensor's edge, EM rows, time steps, triggers),
        /// cut at random byte offsets (inside words and between the words of one vector run)
        /// into small batches: the SIMD kernels give exactly the portable path's events,
        /// triggers and error count, and all equal the reference decoder.
        #[test]
        fn simd_and_portable_paths_give_the_same_events(
            raw in proptest::collection::vec(proptest::prelude::any::<u16>(), 1..4000),
            chunk in 1usize..700,
            cap in 12usize..200,
            dims in 0usize..3,
        ) {
            // Type nibble from the top 4 bits: vectors most often.
            const KINDS: [u16; 16] = [
                ty::VECT_12, ty::VECT_12, ty::VECT_12, ty::VECT_12, ty::VECT_12, ty::VECT_8,
                ty::VECT_8, ty::VECT_BASE_X, ty::VECT_BASE_X, ty::ADDR_Y, ty::ADDR_X,
                ty::TIME_LOW, ty::TIME_HIGH, ty::EM_ADDR_Y, ty::EXT_TRIGGER, 0x7,
            ];
            let mut words = vec![ty::TIME_HIGH << 12];
            words.extend(raw.iter().map(|&r| KINDS[(r >> 12) as usize] << 12 | (r & 0xFFF)));
            let (w, h) = DIMS[dims];
            let want = reference(&words, limit(w), limit(h));
            let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
            let [d512, d2, dp] = every_path(w, h);
            let portable = decode_pieces(dp, &bytes, chunk, cap);
            let avx512 = decode_pieces(d512, &bytes, chunk, cap);
            let avx2 = decode_pieces(d2, &bytes, chunk, cap);
            proptest::prop_assert_eq!(&avx512, &portable, "AVX-512 kernel");
            proptest::prop_assert_eq!(&avx2, &portable, "AVX2 kernel");
            proptest::prop_assert_eq!(&portable, &want);
        }
    }
}
