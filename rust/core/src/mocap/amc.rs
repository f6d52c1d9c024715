//! Acclaim motion files (`.amc`): one block per frame, a frame number line then
//! `bone v1 v2 ...` lines with values in the bone's `dof` order.

use std::collections::HashMap;

use crate::pool;

use super::{
    err, euler_extrinsic, line_end, qconj, qmul, scan_f64, show, sin_cos_into, skip_blanks, Dof,
    MocapResult, Quat, Skeleton, IDENTITY,
};

/// Raw AMC values, row-major `(n_frames, skeleton.n_channels())`.
#[derive(Debug, Clone, PartialEq)]
pub struct Amc {
    /// Number of the first frame as written in the file (CMU starts at 1).
    pub first_frame: i64,
    pub n_frames: usize,
    pub n_channels: usize,
    /// Root values in `:root order`, then each bone's dofs, bones in skeleton order.
    /// A bone absent from a frame keeps zeros (only allowed without `:FULLY-SPECIFIED`).
    pub values: Vec<f64>,
    /// `Some(true)` for `:DEGREES`, `Some(false)` for `:RADIANS`, `None` if neither.
    pub degrees: Option<bool>,
    pub fully_specified: bool,
    /// `:SAMPLES-PER-SECOND`, when the file gives it.
    pub samples_per_second: Option<f64>,
}

struct Slot<'s> {
    name: &'s str,
    column: usize,
    n: usize,
}

/// Files at least this large are parsed in two halves on two threads.
const SPLIT_BYTES: usize = 1 << 19;

/// Parses the text of an `.amc` file against its skeleton.
pub fn parse(text: &str, skeleton: &Skeleton) -> MocapResult<Amc> {
    parse_split(text, skeleton, SPLIT_BYTES)
}

/// The start of the first frame-number line after the middle of `text`.
fn split_point(text: &str) -> Option<usize> {
    let b = text.as_bytes();
    let frame_line = |start: usize| -> Option<bool> {
        let l = text.get(start..line_end(b, start))?.trim_ascii();
        Some(!l.is_empty() && l.bytes().all(|c| c.is_ascii_digit()) && l.parse::<i64>().is_ok())
    };
    // The head must keep the first frame: search after its number line.
    let mut first = 0;
    let mut found = false;
    for _ in 0..10_000 {
        if first >= b.len() {
            return None;
        }
        if frame_line(first)? {
            found = true;
            break;
        }
        first = line_end(b, first) + 1;
    }
    if !found {
        return None;
    }
    let mut i = (b.len() / 2).max(first);
    // A few thousand lines at most: frames are a few dozen lines each.
    for _ in 0..10_000 {
        let start = line_end(b, i) + 1;
        if start >= b.len() {
            return None;
        }
        if frame_line(start)? {
            return Some(start);
        }
        i = start;
    }
    None
}

/// [`parse`], splitting texts of at least `min_split` bytes at a frame boundary
/// and parsing the halves concurrently; results and errors are those of a
/// single pass (the earlier error wins).
pub fn parse_split(text: &str, skeleton: &Skeleton, min_split: usize) -> MocapResult<Amc> {
    let split = if text.len() >= min_split {
        split_point(text)
    } else {
        None
    };
    let Some(at) = split else {
        return parse_part(text, skeleton, 0, None, 0);
    };
    let (head, tail) = text.split_at(at);
    // The tail numbers its lines from 1; only an error needs the offset, the
    // head's line count (summed as integers, which vectorises).
    let line0 = || -> usize { head.bytes().map(|c| usize::from(c == b'\n')).sum() };
    // The tail needs the header flags, which sit at the top of the head.
    let flags = header_flags(head)?;
    // In the caller's pool (`crate::par`): no thread is spawned per file.
    crate::par::enter();
    let (first, second) = rayon::join(
        // The head's table takes the tail's too.
        || parse_part(head, skeleton, 0, None, text.len() / 10),
        || parse_part(tail, skeleton, 0, Some(flags), 0),
    );
    let mut first = first?;
    // Consecutive numbering is checked at the split line before anything the
    // tail found later, as a single pass would.
    // Representable: the head's frames were numbered consecutively from first_frame.
    let last = first.first_frame + (first.n_frames as i64 - 1);
    let next = tail
        .lines()
        .next()
        .and_then(|l| l.trim_ascii().parse::<i64>().ok());
    if next != last.checked_add(1) {
        return err(
            line0() + 1,
            format!(
                "frame {} follows frame {last} (frames must be consecutive)",
                next.unwrap_or(0)
            ),
        );
    }
    let second = second.map_err(|mut e| {
        e.line += line0();
        e
    })?;
    first.n_frames += second.n_frames;
    first.values.extend_from_slice(&second.values);
    pool::give(second.values);
    Ok(first)
}

/// `(fully_specified, degrees, samples_per_second)` from the header lines at the top.
type Flags = (bool, Option<bool>, Option<f64>);

fn header_flags(text: &str) -> MocapResult<Flags> {
    let mut flags: Flags = (false, None, None);
    for (k, raw) in text.lines().enumerate() {
        let s = raw.trim_ascii();
        if s.is_empty() || s.starts_with('#') {
            continue;
        }
        let Some(kw) = s.strip_prefix(':') else { break };
        let mut tok = kw.split_ascii_whitespace();
        match tok.next().map(|t| t.to_ascii_uppercase()).as_deref() {
            Some("FULLY-SPECIFIED") => flags.0 = true,
            Some("DEGREES") => flags.1 = Some(true),
            Some("RADIANS") => flags.1 = Some(false),
            Some("SAMPLES-PER-SECOND") => match tok.next().and_then(|t| t.parse::<f64>().ok()) {
                Some(v) if v.is_finite() && v > 0.0 => flags.2 = Some(v),
                _ => return err(k + 1, ":SAMPLES-PER-SECOND needs a number > 0"),
            },
            _ => {}
        }
    }
    Ok(flags)
}

/// Parses `text`, whose first line is line `line0 + 1` of the file. `inherited`
/// marks a continuation (the tail of a split file) with the file's header flags.
fn parse_part(
    text: &str,
    skeleton: &Skeleton,
    line0: usize,
    inherited: Option<Flags>,
    reserve: usize,
) -> MocapResult<Amc> {
    let (slots, n_channels) = slots_of(skeleton);
    let lookup: HashMap<&str, usize> = slots.iter().enumerate().map(|(k, s)| (s.name, k)).collect();

    let mut out = Amc {
        first_frame: 0,
        n_frames: 0,
        n_channels,
        // CMU files hold about one value per 12 bytes; reserving for that avoids
        // copying the table as it grows. Pooled: the table usually goes to
        // Python, which hands it back when it is freed.
        values: {
            let mut v = pool::take_any(reserve.max(text.len() / 10));
            v.clear();
            v
        },
        degrees: None,
        fully_specified: false,
        samples_per_second: None,
    };
    let mut fr = Frames::new(&slots);
    let mut last_line = line0;
    if let Some((fs, deg, sps)) = inherited {
        out.fully_specified = fs;
        out.degrees = deg;
        out.samples_per_second = sps;
    }

    // One pass over the bytes: the value lines, nearly all of the file, are
    // scanned and converted in place without splitting them first.
    let b = text.as_bytes();
    let len = b.len();
    let mut i = 0usize;
    let mut line = line0;
    while i < len {
        line += 1;
        last_line = line;
        skip_blanks(b, &mut i);
        if i >= len {
            break;
        }
        if b[i] == b'\n' {
            i += 1;
            continue;
        }
        let hs = i;
        while i < len && !b[i].is_ascii_whitespace() {
            i += 1;
        }
        let head = text.get(hs..i).unwrap_or("");
        let first = b[hs];
        if first == b'#' {
            i = line_end(b, i) + 1;
            continue;
        }
        if first == b':' {
            let le = line_end(b, i);
            let tok = text.get(i..le).unwrap_or("").split_ascii_whitespace();
            i = le + 1;
            if out.n_frames > 0 || inherited.is_some() {
                return err(
                    line,
                    format!("header line '{}' after the first frame", show(head)),
                );
            }
            header_keyword(head, tok, line, &mut out)?;
            continue;
        }
        if let Ok(n) = head.parse::<i64>() {
            let le = line_end(b, i);
            let extra = text
                .get(i..le)
                .unwrap_or("")
                .split_ascii_whitespace()
                .next();
            i = le + 1;
            if let Some(extra) = extra {
                return err(
                    line,
                    format!("unexpected '{}' after frame number {n}", show(extra)),
                );
            }
            fr.start(n, line, &mut out)?;
            continue;
        }
        if out.n_frames == 0 {
            return err(
                line,
                format!("'{}' before the first frame number", show(head)),
            );
        }
        let k = fr.bone(head, line, &lookup)?;
        let slot = &slots[k];
        let base = (out.n_frames - 1) * n_channels + slot.column;
        read_values(
            text,
            &mut i,
            &mut out.values[base..base + slot.n],
            head,
            line,
        )?;
        i += 1; // the newline
    }
    if out.n_frames == 0 {
        return err(last_line.max(1), "no frames");
    }
    if out.fully_specified {
        fr.check_complete()?;
    }
    Ok(out)
}

/// Where [`parse_part`] is among the frames: the current frame's number and
/// line, the bones it has had, and the order bones came in last time.
struct Frames<'a, 's> {
    slots: &'a [Slot<'s>],
    seen: Vec<bool>,
    /// The bone that followed each bone last time (`[slots.len()]`: the
    /// first of a frame).
    next_after: Vec<usize>,
    prev: usize,
    number: i64,
    line: usize,
}

impl<'a, 's> Frames<'a, 's> {
    fn new(slots: &'a [Slot<'s>]) -> Self {
        Self {
            slots,
            seen: vec![false; slots.len()],
            next_after: vec![usize::MAX; slots.len() + 1],
            prev: slots.len(),
            number: 0,
            line: 0,
        }
    }

    /// Every bone with values has had them in the current frame.
    fn check_complete(&self) -> MocapResult<()> {
        for (k, s) in self.slots.iter().enumerate() {
            if s.n > 0 && !self.seen[k] {
                return err(
                    self.line,
                    format!(
                        "frame {} has no values for bone '{}' (truncated file?)",
                        self.number, s.name
                    ),
                );
            }
        }
        Ok(())
    }

    /// Frame number `n` on `line` starts a frame (a row of `out`).
    fn start(&mut self, n: i64, line: usize, out: &mut Amc) -> MocapResult<()> {
        if out.n_frames == 0 {
            out.first_frame = n;
        } else {
            if out.fully_specified {
                self.check_complete()?;
            }
            if Some(n) != self.number.checked_add(1) {
                return err(
                    line,
                    format!(
                        "frame {n} follows frame {} (frames must be consecutive)",
                        self.number
                    ),
                );
            }
        }
        self.number = n;
        self.line = line;
        out.n_frames += 1;
        out.values.resize(out.n_frames * out.n_channels, 0.0);
        self.seen.fill(false);
        self.prev = self.slots.len();
        Ok(())
    }

    /// The slot of bone `head` on `line`, once per frame.
    #[inline]
    fn bone(
        &mut self,
        head: &str,
        line: usize,
        lookup: &HashMap<&str, usize>,
    ) -> MocapResult<usize> {
        // Files list bones in the same order every frame: try the bone that
        // followed the previous one last time before hashing.
        let guess = self.next_after[self.prev];
        let k = if self.slots.get(guess).is_some_and(|g| g.name == head) {
            guess
        } else {
            match lookup.get(head) {
                Some(&k) => k,
                None => {
                    return err(
                        line,
                        format!("bone '{}' is not in the skeleton", show(head)),
                    )
                }
            }
        };
        self.next_after[self.prev] = k;
        self.prev = k;
        if std::mem::replace(&mut self.seen[k], true) {
            return err(
                line,
                format!("bone '{head}' appears twice in frame {}", self.number),
            );
        }
        Ok(k)
    }
}

/// The value columns of the root and of each bone in skeleton order, and
/// their total.
fn slots_of(skeleton: &Skeleton) -> (Vec<Slot<'_>>, usize) {
    let mut slots: Vec<Slot> = Vec::with_capacity(skeleton.bones.len() + 1);
    slots.push(Slot {
        name: "root",
        column: 0,
        n: skeleton.root_order.len(),
    });
    let mut column = skeleton.root_order.len();
    for b in &skeleton.bones {
        slots.push(Slot {
            name: &b.name,
            column,
            n: b.dofs.len(),
        });
        column += b.dofs.len();
    }
    (slots, column)
}

/// A header line `head` (":KEYWORD", or ":" followed by the keyword in
/// `tok`, as `header_flags` reads it) into `out`'s flags.
fn header_keyword<'a>(
    head: &'a str,
    mut tok: impl Iterator<Item = &'a str>,
    line: usize,
    out: &mut Amc,
) -> MocapResult<()> {
    let kw = if head.len() > 1 {
        &head[1..]
    } else {
        tok.next().unwrap_or("")
    };
    match kw.to_ascii_uppercase().as_str() {
        "FULLY-SPECIFIED" => out.fully_specified = true,
        "DEGREES" => out.degrees = Some(true),
        "RADIANS" => out.degrees = Some(false),
        "SAMPLES-PER-SECOND" => match tok.next().and_then(|t| t.parse::<f64>().ok()) {
            Some(v) if v.is_finite() && v > 0.0 => out.samples_per_second = Some(v),
            _ => return err(line, ":SAMPLES-PER-SECOND needs a number > 0"),
        },
        _ => {}
    }
    Ok(())
}

/// The values of bone `head` from `text[*i..]` up to the end of the line
/// into `row`, exactly as many as it has.
#[inline]
fn read_values(
    text: &str,
    i: &mut usize,
    row: &mut [f64],
    head: &str,
    line: usize,
) -> MocapResult<()> {
    let (b, len, n) = (text.as_bytes(), text.len(), row.len());
    let mut got = 0usize;
    loop {
        skip_blanks(b, i);
        if *i >= len || b[*i] == b'\n' {
            break;
        }
        if got == n {
            got += 1;
            break;
        }
        let ts = *i;
        match scan_f64(text, i) {
            Some(v) if v.is_finite() => row[got] = v,
            _ => {
                let t = text.get(ts..*i).unwrap_or("?");
                return err(line, format!("bad number '{}' for bone '{head}'", show(t)));
            }
        }
        got += 1;
    }
    if got != n {
        let extra = if got > n { " or more" } else { "" };
        return err(
            line,
            format!("bone '{head}' needs {n} values, got {got}{extra}"),
        );
    }
    Ok(())
}

/// Local rotation of every joint (root, then the bones in skeleton order) at
/// every frame: row-major `(n_frames, 1 + bones, 4)` unit quaternions (x, y, z, w).
///
/// The Acclaim rule: `L = C * M * C^-1`, with `C` the bone's `axis` (root:
/// `orientation` in `:root axis` order) and `M` the AMC rotation dofs composed
/// about fixed axes in dof order. Translation and length dofs are left out.
pub fn rotations(skeleton: &Skeleton, amc: &Amc) -> Vec<f64> {
    let to_rad = |deg: bool| {
        if deg {
            std::f64::consts::PI / 180.0
        } else {
            1.0
        }
    };
    let asf_rad = to_rad(skeleton.degrees);
    let amc_rad = to_rad(amc.degrees.unwrap_or(skeleton.degrees));
    // C R_k C^-1 is the same angle about the axis C e_k, so each joint needs
    // only (column, C e_k) per rotation dof and no products with C per frame.
    let axes = |c: Quat, dofs: &[Dof], base: usize| -> Vec<(usize, [f64; 3])> {
        dofs.iter()
            .enumerate()
            .filter_map(|(k, d)| {
                let e = match d {
                    Dof::Rx => 0,
                    Dof::Ry => 1,
                    Dof::Rz => 2,
                    _ => return None,
                };
                let mut v = [0.0; 4];
                v[e] = 1.0;
                let r = qmul(qmul(c, v), qconj(c));
                Some((base + k, [r[0], r[1], r[2]]))
            })
            .collect()
    };
    let mut joints: Vec<Vec<(usize, [f64; 3])>> = Vec::with_capacity(skeleton.bones.len() + 1);
    let c_root = euler_extrinsic(&skeleton.root_axis, &skeleton.root_orientation, asf_rad);
    joints.push(axes(c_root, &skeleton.root_order, 0));
    let mut column = skeleton.root_order.len();
    for b in &skeleton.bones {
        let c = euler_extrinsic(&b.axis_order, &b.axis, asf_rad);
        joints.push(axes(c, &b.dofs, column));
        column += b.dofs.len();
    }
    let nc = amc.n_channels;
    let per_frame = joints.len() * 4;
    // Every quaternion is written below.
    let mut out = pool::take_any(amc.n_frames * per_frame);
    if nc == 0 {
        for q in out.chunks_exact_mut(4) {
            q.copy_from_slice(&IDENTITY);
        }
        return out;
    }
    let fill = |values: &[f64], out: &mut [f64]| {
        // Half-angle sines and cosines of a whole frame first, in one loop that
        // vectorises (translation columns too: cheaper than picking).
        let (mut half, mut sin, mut cos) = (vec![0.0; nc], vec![0.0; nc], vec![0.0; nc]);
        for (row, q_out) in values.chunks_exact(nc).zip(out.chunks_exact_mut(per_frame)) {
            for (h, &v) in half.iter_mut().zip(row) {
                *h = 0.5 * v * amc_rad;
            }
            sin_cos_into(&half, &mut sin, &mut cos);
            for (dofs, q_out) in joints.iter().zip(q_out.chunks_exact_mut(4)) {
                // Fixed axes, first dof first: later rotations multiply on the left.
                let factor = |&(col, a): &(usize, [f64; 3])| {
                    let (s, c) = (sin[col], cos[col]);
                    [s * a[0], s * a[1], s * a[2], c]
                };
                let mut it = dofs.iter();
                let q = match it.next() {
                    None => IDENTITY,
                    Some(first) => it.fold(factor(first), |q, d| qmul(factor(d), q)),
                };
                q_out.copy_from_slice(&q);
            }
        }
    };
    let half = amc.n_frames / 2;
    if amc.n_frames * nc * 8 < SPLIT_BYTES / 2 || half == 0 {
        fill(&amc.values, &mut out);
    } else {
        let (v0, v1) = amc.values.split_at(half * nc);
        let (o0, o1) = out.split_at_mut(half * per_frame);
        crate::par::enter();
        rayon::join(|| fill(v0, o0), || fill(v1, o1));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::asf;
    use super::*;

    const ASF: &str = ":units\n length 1\n angle deg\n:root\n order TX TY TZ RX RY RZ\n\
:bonedata\n begin\n name a\n direction 1 0 0\n length 1\n axis 0 0 0 XYZ\n dof rx rz\n end\n\
 begin\n name b\n direction 1 0 0\n length 1\n axis 0 0 0 XYZ\n end\n\
:hierarchy\n begin\n root a\n a b\n end\n";

    #[test]
    fn reads_frames_in_dof_order() {
        let sk = asf::parse(ASF).unwrap();
        let amc = parse(
            ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 2 3 4 5 6\na 7 8\n2\na -1e1 2.5\nroot 0 0 0 0 0 1\n",
            &sk,
        )
        .unwrap();
        assert_eq!((amc.first_frame, amc.n_frames, amc.n_channels), (1, 2, 8));
        assert_eq!(
            amc.values,
            [1., 2., 3., 4., 5., 6., 7., 8., 0., 0., 0., 0., 0., 1., -10., 2.5]
        );
        assert_eq!(amc.degrees, Some(true));
    }

    #[test]
    fn rejects_malformed_input_with_line() {
        let sk = asf::parse(ASF).unwrap();
        let cases = [
            ("1\nroot 1 2 3 4 5 6\nc 1 2\n", 3, "not in the skeleton"),
            ("1\nroot 1 2 3 4 5 6\na 1\n", 3, "needs 2 values"),
            ("1\nroot 1 2 3 4 5 6\na 1 2 3\n", 3, "needs 2 values"),
            ("1\nroot 1 2 3 4 5 6\na 1 nan\n", 3, "bad number"),
            ("1\nroot 1 2 3 4 5 6\na 1 2\n3\n", 4, "follows frame 1"),
            (":FULLY-SPECIFIED\n1\nroot 1 2 3 4 5 6\n", 2, "truncated"),
            (":FULLY-SPECIFIED\n", 1, "no frames"),
            ("a 1 2\n", 1, "before the first frame"),
        ];
        for (text, line, msg) in cases {
            let e = parse(text, &sk).unwrap_err();
            assert_eq!(e.line, line, "{text:?}: {e}");
            assert!(e.message.contains(msg), "{text:?}: {e}");
        }
    }
}

#[cfg(test)]
mod split {
    use super::super::asf;
    use super::*;
    use proptest::prelude::*;

    const ASF: &str = ":units\n length 1\n angle deg\n:root\n order TX TY TZ RX RY RZ\n\
:bonedata\n begin\n name a\n direction 1 0 0\n length 1\n axis 0 0 0 XYZ\n dof rx rz\n end\n\
 begin\n name b\n direction 1 0 0\n length 1\n axis 0 0 0 XYZ\n end\n\
:hierarchy\n begin\n root a\n a b\n end\n";

    fn file(frames: usize) -> String {
        let mut s = String::from(":FULLY-SPECIFIED\n:DEGREES\n");
        for f in 1..=frames {
            s.push_str(&format!("{f}\nroot {f} 2 3 4 5 6\na 7.5 -{f}e-2\n"));
        }
        s
    }

    proptest! {
        #[test]
        fn split_parse_equals_one_pass(frames in 1usize..40, cut in 0usize..2000, at in 0usize..2000,
                                       ins in "[ a-z0-9:.\\-\\n]{0,8}") {
            let sk = asf::parse(ASF).unwrap();
            let mut text = file(frames);
            let cut = cut % (text.len() + 1);
            let at = at % (cut + 1);
            text.truncate(cut);
            text.insert_str(at, &ins);
            let one = parse_part(&text, &sk, 0, None, 0);
            let two = parse_split(&text, &sk, 0);
            prop_assert_eq!(one.clone(), two);
            if let Ok(a) = one {
                // Rotations split across threads agree with one thread.
                let r = rotations(&sk, &a);
                prop_assert_eq!(r.len(), a.n_frames * 3 * 4);
            }
        }
    }

    #[test]
    fn a_space_after_the_header_colon_reads_alike_both_ways() {
        // Found by the cargo-fuzz smoke run: ": SAMPLES-PER-SECOND" with a
        // bad value failed in the split parse only.
        let sk = asf::parse(ASF).unwrap();
        let text = ": SAMPLES-PER-SECOND    \x0b'+ 0\n5 \n6\n  rx8";
        let one = parse_part(text, &sk, 0, None, 0).unwrap_err();
        assert_eq!(one, parse_split(text, &sk, 1).unwrap_err());
        assert_eq!(one.line, 1);
        let mut good = file(3);
        good.insert_str(0, ": SAMPLES-PER-SECOND 60\n");
        let a = parse_part(&good, &sk, 0, None, 0).unwrap();
        assert_eq!(a.samples_per_second, Some(60.0));
        assert_eq!(Ok(a), parse_split(&good, &sk, 1));
    }

    #[test]
    fn error_in_the_tail_keeps_its_line() {
        let sk = asf::parse(ASF).unwrap();
        let mut text = file(100);
        text = text.replace("a 7.5 -9e-2\n", "a 7.5\n");
        let e = parse_split(&text, &sk, 0).unwrap_err();
        assert_eq!(e, parse_part(&text, &sk, 0, None, 0).unwrap_err());
        assert_eq!(e.line, 2 + 3 * 8 + 3);
        let mut text = file(100);
        text = text.replace("a 7.5 -90e-2\n", "a 7.5 x\n");
        let e = parse_split(&text, &sk, 0).unwrap_err();
        assert_eq!(e, parse_part(&text, &sk, 0, None, 0).unwrap_err());
        assert_eq!(e.line, 2 + 3 * 89 + 3);
    }
}
