//! Acclaim skeleton files (`.asf`).
//!
//! Values are kept in the file's units: lengths in `1 / length_scale` inches
//! (CMU), angles in degrees or radians as `:units angle` says.

use std::collections::HashMap;

use super::{err, numbers, show, Dof, MocapResult};

/// One `begin ... end` block of `:bonedata`.
#[derive(Debug, Clone, PartialEq)]
pub struct Bone {
    pub name: String,
    /// Unit direction of the bone in the global frame at rest.
    pub direction: [f64; 3],
    /// Length in file units.
    pub length: f64,
    /// Euler angles of the bone's local frame (in `axis_order`), in the file's angle unit.
    pub axis: [f64; 3],
    /// Order of `axis`, e.g. `"XYZ"`.
    pub axis_order: String,
    /// Degrees of freedom in the order the AMC lists their values.
    pub dofs: Vec<Dof>,
    /// `(lo, hi)` per dof, in file units (may be infinite); empty when absent.
    pub limits: Vec<(f64, f64)>,
    /// Joint index of the parent: 0 is the root, `k` is `bones[k - 1]`.
    pub parent: usize,
    /// Line of the bone's `begin`.
    pub line: usize,
}

/// A parsed `.asf` file. Bones are ordered so that parents come before children
/// (the file order when it already is, else depth-first from the root).
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    pub name: String,
    pub mass: f64,
    /// `:units length`: file lengths times `1 / length_scale` are inches.
    pub length_scale: f64,
    /// `:units angle deg` (true) or `rad` (false).
    pub degrees: bool,
    /// `:root order`, the AMC value order of the root.
    pub root_order: Vec<Dof>,
    /// `:root axis`, the Euler order of `root_orientation`.
    pub root_axis: String,
    pub root_position: [f64; 3],
    pub root_orientation: [f64; 3],
    pub bones: Vec<Bone>,
}

impl Skeleton {
    /// Number of AMC values per frame: root dofs, then every bone's dofs in bone order.
    pub fn n_channels(&self) -> usize {
        self.root_order.len() + self.bones.iter().map(|b| b.dofs.len()).sum::<usize>()
    }
}

fn axis_order(token: &str, line: usize) -> MocapResult<String> {
    let up = token.to_ascii_uppercase();
    let mut seen = [false; 3];
    let ok = up.len() == 3
        && up.bytes().all(|c| match c {
            b'X' | b'Y' | b'Z' => !std::mem::replace(&mut seen[(c - b'X') as usize], true),
            _ => false,
        });
    if ok {
        Ok(up)
    } else {
        err(
            line,
            format!("axis order '{}' is not a permutation of XYZ", show(token)),
        )
    }
}

fn dof_list<'a>(
    tokens: impl Iterator<Item = &'a str>,
    line: usize,
    allow_length: bool,
) -> MocapResult<Vec<Dof>> {
    let mut out: Vec<Dof> = Vec::new();
    for t in tokens {
        match Dof::parse(t) {
            Some(Dof::L) if !allow_length => {
                return err(line, "dof 'l' is not allowed for the root");
            }
            Some(d) if out.contains(&d) => {
                return err(line, format!("dof '{}' is listed twice", d.as_str()));
            }
            Some(d) => out.push(d),
            None => return err(line, format!("unknown dof '{}'", show(t))),
        }
    }
    Ok(out)
}

fn limit_numbers(text: &str, line: usize, out: &mut Vec<f64>) -> MocapResult<()> {
    for t in text
        .split(|c: char| c.is_ascii_whitespace() || c == '(' || c == ')' || c == ',')
        .filter(|t| !t.is_empty())
    {
        match t.parse::<f64>() {
            Ok(v) if !v.is_nan() => out.push(v),
            _ => return err(line, format!("bad number '{}' in limits", show(t))),
        }
    }
    Ok(())
}

#[derive(Default)]
struct BoneDraft {
    line: usize,
    name: Option<String>,
    direction: Option<[f64; 3]>,
    length: Option<f64>,
    axis: [f64; 3],
    axis_order: Option<String>,
    dofs: Vec<Dof>,
    limits: Option<Vec<f64>>,
    limits_line: usize,
}

impl BoneDraft {
    fn finish(self) -> MocapResult<Bone> {
        let Some(name) = self.name else {
            return err(self.line, "bone has no 'name'");
        };
        let Some(direction) = self.direction else {
            return err(self.line, format!("bone '{name}' has no 'direction'"));
        };
        let Some(length) = self.length else {
            return err(self.line, format!("bone '{name}' has no 'length'"));
        };
        let limits = match self.limits {
            None => Vec::new(),
            Some(v) => {
                if v.len() != 2 * self.dofs.len() {
                    return err(
                        self.limits_line,
                        format!(
                            "bone '{name}': {} dofs need {} limits pairs, got {} numbers",
                            self.dofs.len(),
                            self.dofs.len(),
                            v.len()
                        ),
                    );
                }
                let pairs: Vec<(f64, f64)> = v.chunks_exact(2).map(|p| (p[0], p[1])).collect();
                if let Some(p) = pairs.iter().find(|p| p.0 > p.1) {
                    return err(
                        self.limits_line,
                        format!("bone '{name}': limits ({} {}) are reversed", p.0, p.1),
                    );
                }
                pairs
            }
        };
        Ok(Bone {
            name,
            direction,
            length,
            axis: self.axis,
            axis_order: self.axis_order.unwrap_or_else(|| "XYZ".to_string()),
            dofs: self.dofs,
            limits,
            parent: 0,
            line: self.line,
        })
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Section {
    Preamble,
    Free,
    Units,
    Root,
    Bonedata,
    Hierarchy,
}

/// Parses the text of an `.asf` file.
pub fn parse(text: &str) -> MocapResult<Skeleton> {
    let mut sk = Skeleton {
        name: String::new(),
        mass: 1.0,
        length_scale: 1.0,
        degrees: true,
        root_order: Vec::new(),
        root_axis: "XYZ".to_string(),
        root_position: [0.0; 3],
        root_orientation: [0.0; 3],
        bones: Vec::new(),
    };
    let mut section = Section::Preamble;
    let mut seen_root = false;
    let mut root_has_order = false;
    let mut bone: Option<BoneDraft> = None;
    let mut bones: Vec<Bone> = Vec::new();
    let mut names: HashMap<String, usize> = HashMap::new();
    // (parent name, child name, line) as listed under :hierarchy.
    let mut links: Vec<(String, String, usize)> = Vec::new();
    let mut hierarchy_line = 0usize;
    let mut in_hierarchy_block = false;
    let mut last_line = 0usize;

    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        last_line = line;
        let s = raw.trim();
        if s.is_empty() || s.starts_with('#') {
            continue;
        }
        let mut tok = s.split_ascii_whitespace();
        let Some(key) = tok.next() else { continue };
        if let Some(kw) = key.strip_prefix(':') {
            if let Some(b) = &bone {
                return err(b.line, "bone block is not closed by 'end'");
            }
            section = match kw.to_ascii_lowercase().as_str() {
                "version" | "documentation" => Section::Free,
                "name" => {
                    sk.name = tok.collect::<Vec<_>>().join(" ");
                    Section::Free
                }
                "units" => Section::Units,
                "root" => {
                    seen_root = true;
                    Section::Root
                }
                "bonedata" => Section::Bonedata,
                "hierarchy" => {
                    hierarchy_line = line;
                    Section::Hierarchy
                }
                // Other sections (e.g. :skin) carry nothing we use.
                _ => Section::Free,
            };
            continue;
        }
        match section {
            Section::Preamble => {
                return err(
                    line,
                    format!(
                        "expected an ASF section such as ':units', got '{}'",
                        show(key)
                    ),
                );
            }
            Section::Free => {}
            Section::Units => units_field(&mut sk, key, &mut tok, line)?,
            Section::Root => root_field(&mut sk, &mut root_has_order, key, &mut tok, line)?,
            Section::Bonedata => {
                bone_field(&mut bone, &mut bones, &mut names, key, &mut tok, s, line)?
            }
            Section::Hierarchy => match key.to_ascii_lowercase().as_str() {
                "begin" => in_hierarchy_block = true,
                "end" => in_hierarchy_block = false,
                _ => {
                    if !in_hierarchy_block {
                        return err(line, format!("expected 'begin', got '{}'", show(key)));
                    }
                    for child in tok {
                        links.push((key.to_string(), child.to_string(), line));
                    }
                }
            },
        }
    }
    if let Some(b) = &bone {
        return err(
            b.line,
            "bone block is not closed by 'end' (truncated file?)",
        );
    }
    if !seen_root {
        return err(last_line.max(1), "no :root section");
    }
    if !root_has_order {
        sk.root_order = vec![Dof::Tx, Dof::Ty, Dof::Tz, Dof::Rx, Dof::Ry, Dof::Rz];
    }
    if bones.is_empty() {
        return err(last_line.max(1), "no bones (missing :bonedata)");
    }
    if hierarchy_line == 0 {
        return err(last_line.max(1), "no :hierarchy section");
    }

    link(&mut sk, bones, &names, &links)?;
    Ok(sk)
}

/// One line of `:root`: order, axis, position or orientation.
fn root_field<'a>(
    sk: &mut Skeleton,
    root_has_order: &mut bool,
    key: &str,
    tok: &mut impl Iterator<Item = &'a str>,
    line: usize,
) -> MocapResult<()> {
    match key.to_ascii_lowercase().as_str() {
        "order" => {
            sk.root_order = dof_list(tok, line, false)?;
            *root_has_order = true;
        }
        "axis" => match tok.next() {
            Some(t) => sk.root_axis = axis_order(t, line)?,
            None => return err(line, "root axis: missing order"),
        },
        "position" => sk.root_position = numbers::<3>(tok, line, "root position")?,
        "orientation" => sk.root_orientation = numbers::<3>(tok, line, "root orientation")?,
        _ => return err(line, format!("unknown :root field '{}'", show(key))),
    }
    Ok(())
}

/// One line of `:units`: mass, length unit or angle unit.
fn units_field<'a>(
    sk: &mut Skeleton,
    key: &str,
    tok: &mut impl Iterator<Item = &'a str>,
    line: usize,
) -> MocapResult<()> {
    match key.to_ascii_lowercase().as_str() {
        "mass" => {
            let [m] = numbers::<1>(tok, line, "mass")?;
            sk.mass = m;
        }
        "length" => {
            let [l] = numbers::<1>(tok, line, "length unit")?;
            if l <= 0.0 {
                return err(line, format!("length unit must be > 0, got {l}"));
            }
            sk.length_scale = l;
        }
        "angle" => match tok.next().map(|t| t.to_ascii_lowercase()).as_deref() {
            Some("deg" | "degree" | "degrees") => sk.degrees = true,
            Some("rad" | "radian" | "radians") => sk.degrees = false,
            other => {
                return err(
                    line,
                    format!(
                        "angle unit must be 'deg' or 'rad', got '{}'",
                        show(other.unwrap_or(""))
                    ),
                )
            }
        },
        _ => {}
    }
    Ok(())
}

/// One line of `:bonedata`: `begin`, a field of the open bone, or `end`,
/// which checks the bone and adds it to `bones` (and its name to `names`).
fn bone_field<'a>(
    bone: &mut Option<BoneDraft>,
    bones: &mut Vec<Bone>,
    names: &mut HashMap<String, usize>,
    key: &str,
    tok: &mut impl Iterator<Item = &'a str>,
    s: &str,
    line: usize,
) -> MocapResult<()> {
    let lkey = key.to_ascii_lowercase();
    if lkey == "begin" {
        if let Some(b) = &bone {
            return err(b.line, "bone block is not closed by 'end'");
        }
        *bone = Some(BoneDraft {
            line,
            ..Default::default()
        });
        return Ok(());
    }
    let Some(b) = bone.as_mut() else {
        return err(
            line,
            format!("expected 'begin' of a bone, got '{}'", show(key)),
        );
    };
    if key.starts_with('(') {
        match b.limits.as_mut() {
            Some(v) => limit_numbers(s, line, v)?,
            None => return err(line, "limits continuation without 'limits'"),
        }
        return Ok(());
    }
    match lkey.as_str() {
        "end" => {
            let done = bone.take().expect("checked above").finish()?;
            if done.name.eq_ignore_ascii_case("root") {
                return err(done.line, "a bone may not be called 'root'");
            }
            if names.contains_key(&done.name) {
                return err(done.line, format!("bone '{}' is defined twice", done.name));
            }
            names.insert(done.name.clone(), bones.len());
            bones.push(done);
        }
        "id" | "bodymass" | "cofmass" => {}
        "name" => match tok.next() {
            Some(n) => b.name = Some(n.to_string()),
            None => return err(line, "bone name is missing"),
        },
        "direction" => b.direction = Some(numbers::<3>(tok, line, "direction")?),
        "length" => {
            let [l] = numbers::<1>(tok, line, "length")?;
            if l < 0.0 {
                return err(line, format!("bone length must be >= 0, got {l}"));
            }
            b.length = Some(l);
        }
        "axis" => {
            b.axis = numbers::<3>(tok, line, "axis")?;
            if let Some(t) = tok.next() {
                b.axis_order = Some(axis_order(t, line)?);
            }
        }
        "dof" => b.dofs = dof_list(tok, line, true)?,
        "limits" => {
            let mut v = Vec::new();
            limit_numbers(&s[key.len()..], line, &mut v)?;
            b.limits = Some(v);
            b.limits_line = line;
        }
        _ => return err(line, format!("unknown bone field '{}'", show(key))),
    }
    Ok(())
}

/// Puts `bones` into `sk` in an order where every parent comes first (file
/// order when it already is), from the `(parent, child, line)` links of the
/// `:hierarchy`; every bone must be linked, once, and reach the root.
fn link(
    sk: &mut Skeleton,
    bones: Vec<Bone>,
    names: &HashMap<String, usize>,
    links: &[(String, String, usize)],
) -> MocapResult<()> {
    // Parent of each bone by name: usize::MAX for the root, None when unlisted.
    let mut parent_of: Vec<Option<usize>> = vec![None; bones.len()];
    for (parent, child, line) in links {
        let p = if parent.eq_ignore_ascii_case("root") {
            usize::MAX
        } else {
            match names.get(parent) {
                Some(&p) => p,
                None => {
                    return err(
                        *line,
                        format!("bone '{}' is not in :bonedata", show(parent)),
                    )
                }
            }
        };
        let Some(&c) = names.get(child) else {
            return err(*line, format!("bone '{}' is not in :bonedata", show(child)));
        };
        if parent_of[c].is_some() {
            return err(*line, format!("bone '{child}' has two parents"));
        }
        if p == c {
            return err(*line, format!("bone '{child}' is its own parent"));
        }
        parent_of[c] = Some(p);
    }
    if let Some(k) = parent_of.iter().position(Option::is_none) {
        return err(
            bones[k].line,
            format!("bone '{}' is not in the :hierarchy", bones[k].name),
        );
    }
    let parent_of: Vec<usize> = parent_of.into_iter().map(|p| p.unwrap_or(0)).collect();

    // Bone order: file order when topological, else depth-first from the root.
    let topological = parent_of
        .iter()
        .enumerate()
        .all(|(k, &p)| p == usize::MAX || p < k);
    let order: Vec<usize> = if topological {
        (0..bones.len()).collect()
    } else {
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); bones.len()];
        let mut roots = Vec::new();
        for (k, &p) in parent_of.iter().enumerate() {
            if p == usize::MAX {
                roots.push(k);
            } else {
                children[p].push(k);
            }
        }
        let mut order = Vec::with_capacity(bones.len());
        let mut stack: Vec<usize> = roots.into_iter().rev().collect();
        while let Some(k) = stack.pop() {
            order.push(k);
            stack.extend(children[k].iter().rev());
        }
        if order.len() != bones.len() {
            let mut reached = vec![false; bones.len()];
            for &k in &order {
                reached[k] = true;
            }
            let k = reached.iter().position(|r| !r).unwrap_or(0);
            return err(
                bones[k].line,
                format!("bone '{}' is not connected to the root", bones[k].name),
            );
        }
        order
    };
    let mut joint_of = vec![0usize; bones.len()];
    for (pos, &k) in order.iter().enumerate() {
        joint_of[k] = pos + 1;
    }
    let mut slots: Vec<Option<Bone>> = bones.into_iter().map(Some).collect();
    for &k in &order {
        let mut b = slots[k].take().expect("each bone appears once in order");
        b.parent = match parent_of[k] {
            usize::MAX => 0,
            p => joint_of[p],
        };
        sk.bones.push(b);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const ASF: &str = "\
# comment
:version 1.10
:name test
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
  free text: with colons
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name b
     direction 0 1 0
     length 2
     axis 0 0 0  XYZ
    dof rz
    limits (-10 10)
  end
  begin
     id 2
     name a
     direction 1 0 0
     length 3
     axis 0 0 20  XYZ
    dof rx ry
    limits (-160.0 20.0)
           (-inf inf)
  end
:hierarchy
  begin
    root a
    a b
  end
";

    #[test]
    fn parses_units_and_reorders_to_parents_first() {
        let sk = parse(ASF).unwrap();
        assert_eq!(sk.length_scale, 0.45);
        assert!(sk.degrees);
        let names: Vec<&str> = sk.bones.iter().map(|b| b.name.as_str()).collect();
        assert_eq!(names, ["a", "b"]);
        assert_eq!(sk.bones[0].parent, 0);
        assert_eq!(sk.bones[1].parent, 1);
        assert_eq!(sk.bones[0].dofs, [Dof::Rx, Dof::Ry]);
        assert_eq!(sk.bones[0].limits[1], (f64::NEG_INFINITY, f64::INFINITY));
        assert_eq!(sk.bones[0].axis, [0.0, 0.0, 20.0]);
        assert_eq!(sk.n_channels(), 6 + 2 + 1);
    }

    #[test]
    fn errors_name_the_line() {
        let bad = ASF.replace("length 3", "length x3");
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.line, 29);
        assert!(e.message.contains("x3"), "{e}");
        let bad = ASF.replace("a b\n", "a c\n");
        let e = parse(&bad).unwrap_err();
        assert!(e.message.contains("'c'"), "{e}");
        let bad = ASF.replace("(-inf inf)", "");
        assert!(parse(&bad).unwrap_err().message.contains("limits"));
        assert!(parse(&ASF[..200]).is_err());
    }
}
