//! Biovision hierarchy files (`.bvh`).
//!
//! The hierarchy is parsed without recursion (an explicit stack), so deeply
//! nested garbage cannot overflow the call stack.

use super::{err, number, qaxis, qmul, scan_f64, show, skip_blanks, MocapResult, IDENTITY};

/// A BVH channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    pub fn parse(token: &str) -> Option<Channel> {
        Some(match token.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }
}

/// A parsed `.bvh` file, in the file's units (angles in degrees).
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    /// `ROOT` and `JOINT` names in file order (parents before children).
    pub names: Vec<String>,
    /// Parent joint index, -1 for the root.
    pub parents: Vec<isize>,
    pub offsets: Vec<[f64; 3]>,
    /// Channels of each joint in file order; the frame table lists them joint by joint.
    pub channels: Vec<Vec<Channel>>,
    /// Joint index of each `End Site`.
    pub end_parents: Vec<usize>,
    pub end_offsets: Vec<[f64; 3]>,
    /// `Frame Time` [s].
    pub frame_time: f64,
    pub n_frames: usize,
    pub n_channels: usize,
    /// Row-major `(n_frames, n_channels)`.
    pub values: Vec<f64>,
}

struct Tokens<'a> {
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
    current: std::str::SplitAsciiWhitespace<'a>,
    line: usize,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str) -> Self {
        Tokens {
            lines: text.lines().enumerate(),
            current: "".split_ascii_whitespace(),
            line: 0,
        }
    }

    fn next(&mut self) -> Option<&'a str> {
        loop {
            if let Some(t) = self.current.next() {
                return Some(t);
            }
            let (i, l) = self.lines.next()?;
            self.line = i + 1;
            self.current = l.split_ascii_whitespace();
        }
    }

    fn expect(&mut self, what: &str) -> MocapResult<&'a str> {
        match self.next() {
            Some(t) => Ok(t),
            None => err(
                self.line.max(1),
                format!("file ends where {what} was expected (truncated file?)"),
            ),
        }
    }

    fn keyword(&mut self, word: &str) -> MocapResult<()> {
        let t = self.expect(&format!("'{word}'"))?;
        if t.eq_ignore_ascii_case(word) {
            Ok(())
        } else {
            err(self.line, format!("expected '{word}', got '{}'", show(t)))
        }
    }

    fn offset(&mut self) -> MocapResult<[f64; 3]> {
        let mut v = [0.0; 3];
        for slot in &mut v {
            let t = self.expect("an OFFSET value")?;
            *slot = number(t, self.line, "OFFSET")?;
        }
        Ok(v)
    }
}

enum Open {
    Joint(usize),
    EndSite(usize),
}

/// Parses the text of a `.bvh` file.
pub fn parse(text: &str) -> MocapResult<Bvh> {
    let mut tk = Tokens::new(text);
    let mut b = Bvh {
        names: Vec::new(),
        parents: Vec::new(),
        offsets: Vec::new(),
        channels: Vec::new(),
        end_parents: Vec::new(),
        end_offsets: Vec::new(),
        frame_time: 0.0,
        n_frames: 0,
        n_channels: 0,
        values: Vec::new(),
    };
    hierarchy(&mut tk, &mut b)?;
    let (n_frames, ft) = motion_header(&mut tk, &b)?;
    b.frame_time = ft;
    frames(&mut tk, &mut b, n_frames, text.len())?;
    Ok(b)
}

/// The HIERARCHY section: joints, offsets, channels and end sites into `b`.
fn hierarchy(tk: &mut Tokens, b: &mut Bvh) -> MocapResult<()> {
    tk.keyword("HIERARCHY")?;
    tk.keyword("ROOT")?;
    let mut has_offset: Vec<bool> = Vec::new();
    let open_joint = |b: &mut Bvh, tk: &mut Tokens, parent: isize| -> MocapResult<usize> {
        let name = tk.expect("a joint name")?;
        if name == "{" {
            return err(tk.line, "joint has no name");
        }
        tk.keyword("{")?;
        b.names.push(name.to_string());
        b.parents.push(parent);
        b.offsets.push([0.0; 3]);
        b.channels.push(Vec::new());
        Ok(b.names.len() - 1)
    };
    let root = open_joint(b, tk, -1)?;
    has_offset.push(false);
    let mut stack = vec![Open::Joint(root)];
    while let Some(top) = stack.last() {
        let t = tk.expect("'}'")?;
        match *top {
            Open::Joint(j) => match t.to_ascii_uppercase().as_str() {
                "OFFSET" => {
                    b.offsets[j] = tk.offset()?;
                    has_offset[j] = true;
                }
                "CHANNELS" => {
                    let chans = channels(tk)?;
                    b.n_channels += chans.len();
                    b.channels[j] = chans;
                }
                "JOINT" => {
                    let k = open_joint(b, tk, j as isize)?;
                    has_offset.push(false);
                    stack.push(Open::Joint(k));
                }
                "END" => {
                    tk.keyword("Site")?;
                    tk.keyword("{")?;
                    b.end_parents.push(j);
                    b.end_offsets.push([0.0; 3]);
                    stack.push(Open::EndSite(b.end_parents.len() - 1));
                }
                "}" => {
                    if !has_offset[j] {
                        return err(tk.line, format!("joint '{}' has no OFFSET", b.names[j]));
                    }
                    stack.pop();
                }
                "ROOT" => return err(tk.line, "only one ROOT is supported"),
                _ => {
                    return err(
                        tk.line,
                        format!("unexpected '{}' in joint '{}'", show(t), b.names[j]),
                    )
                }
            },
            Open::EndSite(e) => match t.to_ascii_uppercase().as_str() {
                "OFFSET" => b.end_offsets[e] = tk.offset()?,
                "}" => {
                    stack.pop();
                }
                _ => return err(tk.line, format!("unexpected '{}' in End Site", show(t))),
            },
        }
    }
    Ok(())
}

/// A CHANNELS line after its keyword: the count and the channel names.
fn channels(tk: &mut Tokens) -> MocapResult<Vec<Channel>> {
    let n = tk.expect("the channel count")?;
    let n = match n.parse::<usize>() {
        Ok(n) if n <= 6 => n,
        _ => return err(tk.line, format!("bad channel count '{}'", show(n))),
    };
    let mut chans = Vec::with_capacity(n);
    for _ in 0..n {
        let c = tk.expect("a channel name")?;
        match Channel::parse(c) {
            Some(c) if chans.contains(&c) => {
                return err(tk.line, format!("channel {} listed twice", c.as_str()))
            }
            Some(c) => chans.push(c),
            None => return err(tk.line, format!("unknown channel '{}'", show(c))),
        }
    }
    Ok(chans)
}

/// The MOTION header: `(frame count, frame time [s])`.
fn motion_header(tk: &mut Tokens, b: &Bvh) -> MocapResult<(usize, f64)> {
    let t = tk.expect("'MOTION'")?;
    if t.eq_ignore_ascii_case("ROOT") {
        return err(tk.line, "only one ROOT is supported");
    }
    if !t.eq_ignore_ascii_case("MOTION") {
        return err(tk.line, format!("expected 'MOTION', got '{}'", show(t)));
    }
    if b.n_channels == 0 {
        return err(tk.line, "the hierarchy has no CHANNELS");
    }
    tk.keyword("Frames:")?;
    let t = tk.expect("the frame count")?;
    let n_frames = match t.parse::<usize>() {
        Ok(n) => n,
        Err(_) => return err(tk.line, format!("bad frame count '{}'", show(t))),
    };
    if n_frames == 0 {
        return err(tk.line, "no frames (Frames: 0, empty MOTION)");
    }
    tk.keyword("Frame")?;
    tk.keyword("Time:")?;
    let t = tk.expect("the frame time")?;
    let ft = number(t, tk.line, "Frame Time")?;
    if ft <= 0.0 {
        return err(tk.line, format!("Frame Time must be > 0, got {ft}"));
    }
    if let Some(extra) = tk.current.next() {
        return err(
            tk.line,
            format!("unexpected '{}' after Frame Time", show(extra)),
        );
    }
    Ok((n_frames, ft))
}

/// The frame lines, `n_frames` of them, into `b.values`; `size` is the
/// text's length (which bounds the capacity, whatever `Frames:` claims).
fn frames(tk: &mut Tokens, b: &mut Bvh, n_frames: usize, size: usize) -> MocapResult<()> {
    let nc = b.n_channels;
    // Capacity is bounded by the text size, whatever `Frames:` claims.
    b.values
        .reserve(n_frames.saturating_mul(nc).min(size / 2 + 1));
    let mut last = tk.line;
    for (i, l) in tk.lines.by_ref() {
        let line = i + 1;
        last = line;
        let s = l.trim_ascii();
        if s.is_empty() {
            continue;
        }
        if b.n_frames == n_frames {
            return err(line, format!("more frame lines than 'Frames: {n_frames}'"));
        }
        let start = b.values.len();
        let bytes = s.as_bytes();
        let mut i = 0;
        loop {
            skip_blanks(bytes, &mut i);
            if i >= bytes.len() {
                break;
            }
            if b.values.len() - start == nc {
                b.values.push(0.0);
                break;
            }
            let ts = i;
            match scan_f64(s, &mut i) {
                Some(v) if v.is_finite() => b.values.push(v),
                _ => {
                    let t = s.get(ts..i).unwrap_or("?");
                    return err(line, format!("bad number '{}'", show(t)));
                }
            }
        }
        let got = b.values.len() - start;
        if got != nc {
            let more = if got > nc { " or more" } else { "" };
            return err(line, format!("expected {nc} values, got {got}{more}"));
        }
        b.n_frames += 1;
    }
    if b.n_frames < n_frames {
        return err(
            last,
            format!(
                "file ends after {} of {n_frames} frames (truncated file?)",
                b.n_frames
            ),
        );
    }
    Ok(())
}

impl Channel {
    fn rotation_axis(self) -> Option<usize> {
        match self {
            Channel::Xrotation => Some(0),
            Channel::Yrotation => Some(1),
            Channel::Zrotation => Some(2),
            _ => None,
        }
    }
}

/// Local rotation of every joint at every frame: row-major `(n_frames, joints, 4)`
/// unit quaternions (x, y, z, w), the rotation channels composed in channel order
/// about the moving axes (`Zrotation Yrotation Xrotation` is `Rz * Ry * Rx`).
pub fn rotations(b: &Bvh) -> Vec<f64> {
    let to_rad = std::f64::consts::PI / 180.0;
    let mut joints: Vec<Vec<(usize, usize)>> = Vec::with_capacity(b.names.len());
    let mut column = 0;
    for chans in &b.channels {
        joints.push(
            chans
                .iter()
                .enumerate()
                .filter_map(|(k, c)| c.rotation_axis().map(|ax| (column + k, ax)))
                .collect(),
        );
        column += chans.len();
    }
    let nc = b.n_channels;
    let mut out = Vec::with_capacity(b.n_frames * joints.len() * 4);
    for f in 0..b.n_frames {
        let row = &b.values[f * nc..(f + 1) * nc];
        for dofs in &joints {
            let q = dofs.iter().fold(IDENTITY, |q, &(col, ax)| {
                qmul(q, qaxis(ax, row[col] * to_rad))
            });
            out.extend_from_slice(&q);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const BVH: &str = "HIERARCHY
ROOT hip
{
  OFFSET 0 100 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT leg
  {
    OFFSET 10 -50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 4 5 6 7 8 9
0 0 0 0 0 0 0 0 -9.5
";

    #[test]
    fn reads_hierarchy_and_frames() {
        let b = parse(BVH).unwrap();
        assert_eq!(b.names, ["hip", "leg"]);
        assert_eq!(b.parents, [-1, 0]);
        assert_eq!(b.offsets[1], [10.0, -50.0, 0.0]);
        assert_eq!(
            b.channels[1],
            [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation]
        );
        assert_eq!((b.end_parents[0], b.end_offsets[0]), (1, [0.0, -40.0, 0.0]));
        assert_eq!((b.n_frames, b.n_channels), (2, 9));
        assert_eq!(b.values[17], -9.5);
        assert!((b.frame_time - 0.0333333).abs() < 1e-12);
    }

    #[test]
    fn rejects_malformed_input_with_line() {
        let cases = [
            (BVH.replace("Frames: 2", "Frames: 3"), 20, "truncated"),
            (BVH.replace("Frames: 2", "Frames: 0"), 17, "empty MOTION"),
            (BVH.replace("7 8 9", "7 8"), 19, "expected 9 values, got 8"),
            (BVH.replace("7 8 9", "7 8 x"), 19, "bad number 'x'"),
            (
                BVH.replace("Xrotation Yrotation", "Xrotation Wrotation"),
                9,
                "unknown channel",
            ),
            (BVH[..60].to_string(), 5, "truncated"),
        ];
        for (text, line, msg) in cases {
            let e = parse(&text).unwrap_err();
            assert_eq!(e.line, line, "{e}");
            assert!(e.message.contains(msg), "{e}");
        }
    }

    #[test]
    fn deep_nesting_does_not_overflow() {
        let mut s = String::from("HIERARCHY\nROOT r\n{\n");
        for _ in 0..200_000 {
            s.push_str("JOINT j {\n");
        }
        assert!(parse(&s).is_err());
    }
}
