//! Motion capture readers: Acclaim ASF/AMC (the CMU database) and Biovision BVH.
//!
//! The readers only turn text into numbers: skeleton metadata plus a row-major
//! `(frames, channels)` table of the raw channel values, in the file's units.
//! Building rotations and forward kinematics is left to the caller (the Python
//! layer does it batched with scipy). Every failure is a [`MocapError`] naming
//! the 1-based line; nothing here panics on malformed input, and nothing
//! allocates more than a small multiple of the input size.
//!
//! Speed: one pass over the bytes, numbers converted in place (Clinger's exact
//! fast path, else `str::parse`), and AMC files over 512 KB parsed in two
//! halves on two threads, with the same results and errors as one pass.

pub mod amc;
pub mod asf;
pub mod bvh;

use std::fmt;

pub use amc::Amc;
pub use asf::{Bone, Skeleton};
pub use bvh::{Bvh, Channel};

/// A parse failure at a 1-based line of the input.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MocapError {
    pub line: usize,
    pub message: String,
}

impl fmt::Display for MocapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}: {}", self.line, self.message)
    }
}

impl std::error::Error for MocapError {}

pub type MocapResult<T> = std::result::Result<T, MocapError>;

pub(crate) fn err<T>(line: usize, message: impl Into<String>) -> MocapResult<T> {
    Err(MocapError {
        line,
        message: message.into(),
    })
}

/// Shortens a token for an error message so garbage input gives readable errors.
pub(crate) fn show(token: &str) -> String {
    const MAX: usize = 40;
    if token.chars().count() <= MAX {
        token.to_string()
    } else {
        let head: String = token.chars().take(MAX).collect();
        format!("{head}...")
    }
}

const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// Parses a decimal number. Short plain decimals (all of mocap) take Clinger's
/// fast path, exact because mantissa and power of ten are both exact in f64 and
/// one multiplication or division rounds correctly; anything else goes to
/// `str::parse`, so results are bit-identical to it.
#[inline]
pub(crate) fn parse_f64(token: &str) -> Option<f64> {
    let b = token.as_bytes();
    let (neg, mut i) = match b.first() {
        Some(b'-') => (true, 1),
        Some(b'+') => (false, 1),
        _ => (false, 0),
    };
    let mut mant: u64 = 0;
    let mut digits = 0u32;
    let mut exp: i32 = 0;
    while i < b.len() && b[i].is_ascii_digit() {
        mant = mant * 10 + u64::from(b[i] - b'0');
        digits += 1;
        i += 1;
        if digits > 18 {
            return token.parse().ok();
        }
    }
    if i < b.len() && b[i] == b'.' {
        i += 1;
        while i < b.len() && b[i].is_ascii_digit() {
            mant = mant * 10 + u64::from(b[i] - b'0');
            digits += 1;
            exp -= 1;
            i += 1;
            if digits > 18 {
                return token.parse().ok();
            }
        }
    }
    if digits == 0 {
        return token.parse().ok();
    }
    if i < b.len() && (b[i] == b'e' || b[i] == b'E') {
        i += 1;
        let eneg = match b.get(i) {
            Some(b'-') => {
                i += 1;
                true
            }
            Some(b'+') => {
                i += 1;
                false
            }
            _ => false,
        };
        let start = i;
        let mut e: i32 = 0;
        while i < b.len() && b[i].is_ascii_digit() && i - start < 5 {
            e = e * 10 + i32::from(b[i] - b'0');
            i += 1;
        }
        if i == start {
            return None;
        }
        exp += if eneg { -e } else { e };
    }
    if i != b.len() || mant >= 1 << 53 || !(-22..=22).contains(&exp) {
        return token.parse().ok();
    }
    let m = mant as f64;
    let v = if exp < 0 {
        m / POW10[(-exp) as usize]
    } else {
        m * POW10[exp as usize]
    };
    Some(if neg { -v } else { v })
}

/// Appends the ASCII digits at `b[*j..]` to `mant` while `digits < 18`
/// (as `mant = 10 mant + d`), moving `*j` past them; returns how many.
/// Eight bytes at a time where they are available (SWAR), else one by one.
#[inline(always)]
fn take_digits(b: &[u8], j: &mut usize, mant: &mut u64, digits: &mut u32) -> u32 {
    const POW10_U64: [u64; 9] = [
        1,
        10,
        100,
        1_000,
        10_000,
        100_000,
        1_000_000,
        10_000_000,
        100_000_000,
    ];
    let start = *j;
    while *digits + 8 <= 18 {
        let Some(word) = b.get(*j..*j + 8) else {
            break;
        };
        let w = u64::from_le_bytes(word.try_into().expect("8 bytes"));
        // Digit values in the low nibble; a byte is a digit iff it is < 10,
        // tested in bit 7 without carries between bytes.
        let x = w ^ 0x3030_3030_3030_3030;
        let y = x & 0x7f7f_7f7f_7f7f_7f7f;
        let non = ((y + 0x7676_7676_7676_7676) | x) & 0x8080_8080_8080_8080;
        let n = if non == 0 {
            8
        } else {
            non.trailing_zeros() / 8
        };
        if n > 0 {
            // The n leading digits, right-aligned behind zeros, combined in
            // pairs, then quads, then the whole word.
            let keep = if n == 8 {
                x
            } else {
                x & ((1u64 << (8 * n)) - 1)
            };
            let v = keep << (8 * (8 - n));
            let v = v.wrapping_mul(10).wrapping_add(v >> 8);
            let v = ((v & 0x0000_00ff_0000_00ff).wrapping_mul(100 + (1_000_000 << 32)))
                .wrapping_add(((v >> 16) & 0x0000_00ff_0000_00ff).wrapping_mul(1 + (10_000 << 32)))
                >> 32;
            *mant = *mant * POW10_U64[n as usize] + v;
            *digits += n;
            *j += n as usize;
        }
        if n < 8 {
            return (*j - start) as u32;
        }
    }
    while *j < b.len() && b[*j].is_ascii_digit() && *digits < 18 {
        *mant = *mant * 10 + u64::from(b[*j] - b'0');
        *digits += 1;
        *j += 1;
    }
    (*j - start) as u32
}

/// Parses the number token that starts at `text[*i]` and moves `*i` past it
/// (to the next ASCII whitespace or the end). Same results as [`parse_f64`] on
/// the token, in one pass over its bytes.
#[inline]
pub(crate) fn scan_f64(text: &str, i: &mut usize) -> Option<f64> {
    let b = text.as_bytes();
    let len = b.len();
    let start = *i;
    let mut j = start;
    let neg = j < len && b[j] == b'-';
    if j < len && (b[j] == b'-' || b[j] == b'+') {
        j += 1;
    }
    let mut mant: u64 = 0;
    let mut digits = 0u32;
    let mut exp: i32 = 0;
    take_digits(b, &mut j, &mut mant, &mut digits);
    if j < len && b[j] == b'.' {
        j += 1;
        exp -= take_digits(b, &mut j, &mut mant, &mut digits) as i32;
    }
    let mut ok = digits > 0;
    if ok && j < len && (b[j] | 0x20) == b'e' {
        j += 1;
        let eneg = j < len && b[j] == b'-';
        if j < len && (b[j] == b'-' || b[j] == b'+') {
            j += 1;
        }
        let es = j;
        let mut e: i32 = 0;
        while j < len && b[j].is_ascii_digit() && j - es < 4 {
            e = e * 10 + i32::from(b[j] - b'0');
            j += 1;
        }
        ok = j > es;
        exp += if eneg { -e } else { e };
    }
    if ok && (j == len || b[j].is_ascii_whitespace()) && mant < 1 << 53 && (-22..=22).contains(&exp)
    {
        *i = j;
        let m = mant as f64;
        let v = if exp < 0 {
            m / POW10[(-exp) as usize]
        } else {
            m * POW10[exp as usize]
        };
        return Some(if neg { -v } else { v });
    }
    while j < len && !b[j].is_ascii_whitespace() {
        j += 1;
    }
    *i = j;
    text.get(start..j)?.parse().ok()
}

/// Moves `*i` over spaces, tabs and carriage returns, stopping at a newline.
#[inline]
pub(crate) fn skip_blanks(b: &[u8], i: &mut usize) {
    while *i < b.len() && b[*i] != b'\n' && b[*i].is_ascii_whitespace() {
        *i += 1;
    }
}

/// Index of the newline ending the line that contains `b[i]` (or `b.len()`).
#[inline]
pub(crate) fn line_end(b: &[u8], i: usize) -> usize {
    b[i.min(b.len())..]
        .iter()
        .position(|&c| c == b'\n')
        .map_or(b.len(), |p| i + p)
}

/// A finite number, or an error naming what it was meant to be.
pub(crate) fn number(token: &str, line: usize, what: &str) -> MocapResult<f64> {
    match parse_f64(token) {
        Some(v) if v.is_finite() => Ok(v),
        _ => err(line, format!("bad number '{}' for {what}", show(token))),
    }
}

/// Parses exactly `N` finite numbers from `tokens`.
pub(crate) fn numbers<'a, const N: usize>(
    tokens: &mut impl Iterator<Item = &'a str>,
    line: usize,
    what: &str,
) -> MocapResult<[f64; N]> {
    let mut out = [0.0; N];
    for (k, slot) in out.iter_mut().enumerate() {
        match tokens.next() {
            Some(t) => *slot = number(t, line, what)?,
            None => return err(line, format!("{what}: expected {N} numbers, got {k}")),
        }
    }
    Ok(out)
}

/// A degree of freedom of an ASF bone or of the root (`:root order`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dof {
    Tx,
    Ty,
    Tz,
    Rx,
    Ry,
    Rz,
    /// Bone length change.
    L,
}

impl Dof {
    pub fn parse(token: &str) -> Option<Dof> {
        Some(match token.to_ascii_lowercase().as_str() {
            "tx" => Dof::Tx,
            "ty" => Dof::Ty,
            "tz" => Dof::Tz,
            "rx" => Dof::Rx,
            "ry" => Dof::Ry,
            "rz" => Dof::Rz,
            "l" => Dof::L,
            _ => return None,
        })
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Dof::Tx => "tx",
            Dof::Ty => "ty",
            Dof::Tz => "tz",
            Dof::Rx => "rx",
            Dof::Ry => "ry",
            Dof::Rz => "rz",
            Dof::L => "l",
        }
    }
}

/// A unit quaternion, scalar-last `(x, y, z, w)`.
pub type Quat = [f64; 4];

pub const IDENTITY: Quat = [0.0, 0.0, 0.0, 1.0];

/// Hamilton product `a * b` (apply `b` first).
#[inline]
pub fn qmul(a: Quat, b: Quat) -> Quat {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

#[inline]
pub fn qconj(q: Quat) -> Quat {
    [-q[0], -q[1], -q[2], q[3]]
}

/// `(sin x, cos x)` within about 1 ulp, and faster than two libm calls:
/// Cody-Waite reduction by pi/2 (fdlibm's two-part constant, exact for
/// |x| < 1e5) and Taylor polynomials on [-pi/4, pi/4], whose truncation error
/// is below 1e-19.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if x.is_nan() || x.abs() >= 1e5 {
        return x.sin_cos();
    }
    reduced_sin_cos(x)
}

/// [`sin_cos`] of every `x` into `s` and `c`, in a loop that vectorises
/// (the AVX build rounds in registers; baseline x86-64 calls libm to round).
pub fn sin_cos_into(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    crate::simd::dispatch(
        #[inline(always)]
        |_| sin_cos_into_impl(x, s, c),
    )
}

#[inline(always)]
fn sin_cos_into_impl(x: &[f64], s: &mut [f64], c: &mut [f64]) {
    let mut rare = false;
    for ((&x, s), c) in x.iter().zip(s.iter_mut()).zip(c.iter_mut()) {
        (*s, *c) = reduced_sin_cos(x);
        rare |= x.is_nan() || x.abs() >= 1e5;
    }
    if rare {
        for ((&x, s), c) in x.iter().zip(s.iter_mut()).zip(c.iter_mut()) {
            if x.is_nan() || x.abs() >= 1e5 {
                (*s, *c) = x.sin_cos();
            }
        }
    }
}

/// The body of [`sin_cos`] for |x| < 1e5, without branches: the quadrant
/// is picked by selects, so loops over it vectorise.
#[inline(always)]
fn reduced_sin_cos(x: f64) -> (f64, f64) {
    const PIO2_1: f64 = 1.5707963267341256;
    const PIO2_1T: f64 = 6.077100506506192e-11;
    // Rounding half away from zero; exact in f64 for |x| < 1e5.
    let y = x * std::f64::consts::FRAC_2_PI;
    let k = (y + 0.5f64.copysign(y)).trunc();
    let r = (x - k * PIO2_1) - k * PIO2_1T;
    let r2 = r * r;
    // 1/n! for the odd (sin) and even (cos) terms, highest first.
    const S: [f64; 8] = [
        1.0 / 355_687_428_096_000.0,
        -1.0 / 1_307_674_368_000.0,
        1.0 / 6_227_020_800.0,
        -1.0 / 39_916_800.0,
        1.0 / 362_880.0,
        -1.0 / 5_040.0,
        1.0 / 120.0,
        -1.0 / 6.0,
    ];
    const C: [f64; 8] = [
        -1.0 / 6_402_373_705_728_000.0,
        1.0 / 20_922_789_888_000.0,
        -1.0 / 87_178_291_200.0,
        1.0 / 479_001_600.0,
        -1.0 / 3_628_800.0,
        1.0 / 40_320.0,
        -1.0 / 720.0,
        1.0 / 24.0,
    ];
    let ps = S.iter().fold(0.0, |acc, &c| acc * r2 + c);
    let sin = r + r * r2 * ps;
    let pc = C.iter().fold(0.0, |acc, &c| acc * r2 + c);
    let cos = 1.0 - 0.5 * r2 + r2 * r2 * pc;
    // Quadrant k mod 4 in 0..4, as a float.
    let q = k - 4.0 * (k * 0.25).floor();
    let swap = q == 1.0 || q == 3.0;
    let (s0, c0) = if swap { (cos, sin) } else { (sin, cos) };
    let s_neg = q >= 2.0;
    let c_neg = q == 1.0 || q == 2.0;
    (if s_neg { -s0 } else { s0 }, if c_neg { -c0 } else { c0 })
}

/// Rotation by `angle` [rad] about axis 0 (x), 1 (y) or 2 (z).
#[inline]
pub fn qaxis(axis: usize, angle: f64) -> Quat {
    let (s, c) = sin_cos(0.5 * angle);
    let mut q = [0.0, 0.0, 0.0, c];
    q[axis] = s;
    q
}

/// Index 0..3 of an axis letter.
pub(crate) fn axis_index(c: u8) -> usize {
    match c.to_ascii_lowercase() {
        b'x' => 0,
        b'y' => 1,
        _ => 2,
    }
}

/// Rotations about the fixed axes `order` (e.g. `"XYZ"`), first listed first.
pub fn euler_extrinsic(order: &str, angles: &[f64], to_rad: f64) -> Quat {
    order.bytes().zip(angles).fold(IDENTITY, |q, (c, &a)| {
        qmul(qaxis(axis_index(c), a * to_rad), q)
    })
}

#[cfg(test)]
mod fuzz {
    use proptest::prelude::*;

    const ASF: &str =
        ":units\n length 0.45\n angle deg\n:root\n order TX TY TZ RX RY RZ\n axis XYZ\n\
:bonedata\n begin\n id 1\n name a\n direction 1 0 0\n length 1\n axis 0 0 20 XYZ\n dof rx rz\n\
 limits (-10 10)\n (-5 5)\n end\n begin\n name b\n direction 0 1 0\n length 2\n end\n\
:hierarchy\n begin\n root a\n a b\n end\n";
    const AMC: &str =
        ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 2 3 4 5 6\na 7 8\n2\nroot 0 0 0 0 0 1\na 1 2\n";
    const BVH: &str = "HIERARCHY\nROOT h\n{\n OFFSET 0 1 0\n CHANNELS 6 Xposition Yposition \
Zposition Zrotation Yrotation Xrotation\n JOINT k\n {\n  OFFSET 1 0 0\n  CHANNELS 3 Zrotation \
Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n}\nMOTION\nFrames: 2\n\
Frame Time: 0.1\n1 2 3 4 5 6 7 8 9\n0 0 0 0 0 0 0 0 1\n";

    fn mutate(base: &str, cut: usize, at: usize, insert: &str) -> String {
        let b = base.as_bytes();
        let cut = cut % (b.len() + 1);
        let at = at % (cut + 1);
        let mut v = b[..cut].to_vec();
        v.splice(at..at, insert.bytes());
        String::from_utf8_lossy(&v).into_owned()
    }

    proptest! {
        #[test]
        fn fast_float_path_is_exact(m in 0u64..(1 << 53), e in -30i32..30, neg: bool) {
            let t = format!("{}{m}e{e}", if neg { "-" } else { "" });
            prop_assert_eq!(super::parse_f64(&t), t.parse::<f64>().ok());
            let mut d = m.to_string();
            if d.len() > 3 {
                d.insert(d.len() - 3, '.');
            }
            prop_assert_eq!(super::parse_f64(&d), d.parse::<f64>().ok());
        }

        #[test]
        fn parse_f64_agrees_with_std(s in "[-+]?[0-9]{0,20}(\\.[0-9]{0,20})?([eE][-+]?[0-9]{0,6})?") {
            prop_assert_eq!(super::parse_f64(&s), s.parse::<f64>().ok());
            let text = format!("{s} 1");
            let mut i = 0;
            prop_assert_eq!(super::scan_f64(&text, &mut i), s.parse::<f64>().ok());
            prop_assert_eq!(i, s.len());
        }

        #[test]
        fn scan_f64_stops_at_the_token(
            lead in "[ a]{0,9}",
            s in "[-+]?[0-9]{0,12}(\\.[0-9]{0,12})?",
            sep in "[ \t\n]",
            tail in "[0-9a-z.\u{e9}]{0,12}",
        ) {
            // Tokens at any offset, with digits and multi-byte text after them:
            // the eight-byte reads must not run past the token.
            let text = format!("{lead}{s}{sep}{tail}");
            let mut i = lead.len();
            prop_assert_eq!(super::scan_f64(&text, &mut i), s.parse::<f64>().ok());
            if s.parse::<f64>().is_ok() {
                prop_assert_eq!(i, lead.len() + s.len());
            }
        }

        #[test]
        fn sin_cos_into_equals_sin_cos(
            xs in proptest::collection::vec(prop_oneof![-7.0f64..7.0, -2e5f64..2e5], 0..40),
        ) {
            let mut xs = xs;
            xs.push(f64::NAN);
            let (mut s, mut c) = (vec![0.0; xs.len()], vec![0.0; xs.len()]);
            super::sin_cos_into(&xs, &mut s, &mut c);
            for (k, &x) in xs.iter().enumerate() {
                let (s1, c1) = super::sin_cos(x);
                prop_assert!(s[k].to_bits() == s1.to_bits() || (s[k].is_nan() && s1.is_nan()), "sin {x}");
                prop_assert!(c[k].to_bits() == c1.to_bits() || (c[k].is_nan() && c1.is_nan()), "cos {x}");
            }
        }

        #[test]
        fn sin_cos_matches_libm(x in -2e5f64..2e5, small in -7.0f64..7.0) {
            for v in [x, small, small * 1e-6] {
                let (s, c) = super::sin_cos(v);
                prop_assert!((s - v.sin()).abs() <= 4e-16, "sin {v}: {s} vs {}", v.sin());
                prop_assert!((c - v.cos()).abs() <= 4e-16, "cos {v}: {c} vs {}", v.cos());
            }
        }

        #[test]
        fn garbage_never_panics(s in "\\PC*") {
            let _ = super::asf::parse(&s);
            let _ = super::bvh::parse(&s);
            let sk = super::asf::parse(ASF).unwrap();
            let _ = super::amc::parse(&s, &sk);
        }

        #[test]
        fn mutated_files_never_panic(cut in 0usize..400, at in 0usize..400,
                                     ins in "[ a-z0-9:(){}.\\-\\n]{0,12}") {
            let _ = super::asf::parse(&mutate(ASF, cut, at, &ins));
            let _ = super::bvh::parse(&mutate(BVH, cut, at, &ins));
            let sk = super::asf::parse(ASF).unwrap();
            let _ = super::amc::parse(&mutate(AMC, cut, at, &ins), &sk);
        }
    }
}
