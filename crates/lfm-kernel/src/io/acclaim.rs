//! The CMU Acclaim readers: ASF skeletons and AMC motions, as found in the real CMU files
//! (`shared/data/cmu/FORMAT.md`).
//!
//! - Lines are split on any whitespace after removing `\r` (CRLF files work); blank lines and
//!   lines whose first non-blank character is `#` are skipped.
//! - The channels come from the ASF: `root` first with its `:root order` (`TX TY TZ RX RY RZ`
//!   → `root.tx … root.rz`), then every bone of `:bonedata` in file order with the DOFs of its
//!   `dof` line (`ltibia.rx`; bones without a `dof` line have no channel). Bone blocks are read
//!   by the first word of each line, not by position.
//! - AMC frames are parsed by bone name (CMU's AMC line order differs from the ASF order). A
//!   frame starts with a line holding only its number; numbers need not start at 1 but must
//!   be consecutive. Every bone with DOFs must appear once per frame with one value per DOF; a
//!   frame that misses a bone is an error naming it, except the file's last frame, which is
//!   dropped with a warning (real CMU files end that way). Numbers may use three-digit
//!   exponents (`-1.90833e-014`). Values are kept as stored (degrees, ASF length units).

use std::collections::HashMap;

use super::ReadError;

/// A bone of an ASF skeleton and its DOFs, in `dof`-line order (lowercase).
#[derive(Debug, Clone, PartialEq)]
pub struct Bone {
    /// The bone's name (`root` for the root).
    pub name: String,
    /// Its DOFs (`rx`, `ry`, `rz`, `tx`, …), lowercase.
    pub dofs: Vec<String>,
}

/// An ASF skeleton reduced to what reading AMC needs: the bones with their DOFs.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    bones: Vec<Bone>,
    offsets: Vec<usize>,
    by_name: HashMap<String, usize>,
}

fn lines(text: &str) -> impl Iterator<Item = (u64, Vec<&str>)> {
    text.split('\n').enumerate().filter_map(|(i, l)| {
        let l = l.strip_suffix('\r').unwrap_or(l);
        let tokens: Vec<&str> = l.split_whitespace().collect();
        if tokens.is_empty() || tokens[0].starts_with('#') {
            None
        } else {
            Some((i as u64 + 1, tokens))
        }
    })
}

fn utf8<'a>(file: &str, bytes: &'a [u8]) -> Result<&'a str, ReadError> {
    std::str::from_utf8(bytes).map_err(|e| {
        let line = bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1;
        ReadError::at_line(file, line as u64, "not text (invalid UTF-8)")
    })
}

impl Skeleton {
    /// Parses an ASF file held in memory (`file` is the name used in messages).
    ///
    /// # Errors
    /// Not text, no `:root` section or no `order` line in it, a bone block without a name or
    /// outside `begin … end`, a bone defined twice, or a `dof` line with no DOF.
    pub fn parse(file: &str, bytes: &[u8]) -> Result<Self, ReadError> {
        let text = utf8(file, bytes)?;
        let mut section = String::new();
        let mut root: Option<Vec<String>> = None;
        let mut bones: Vec<Bone> = Vec::new();
        let mut block: Option<(u64, Option<String>, Vec<String>)> = None;
        for (line, tok) in lines(text) {
            if tok[0].starts_with(':') {
                if let Some((start, ..)) = block {
                    return Err(ReadError::at_line(
                        file,
                        start,
                        "bone block `begin` is not closed by `end`",
                    ));
                }
                section = tok[0].to_ascii_lowercase();
                continue;
            }
            match section.as_str() {
                ":root" if tok[0].eq_ignore_ascii_case("order") => {
                    root = Some(tok[1..].iter().map(|t| t.to_ascii_lowercase()).collect());
                }
                ":bonedata" => match (tok[0], &mut block) {
                    ("begin", None) => block = Some((line, None, Vec::new())),
                    ("begin", Some(_)) => {
                        return Err(ReadError::at_line(
                            file,
                            line,
                            "`begin` inside a bone block (missing `end`)",
                        ));
                    }
                    ("end", Some(_)) => {
                        let (start, name, dofs) = block.take().expect("in a block");
                        let name = name.ok_or_else(|| {
                            ReadError::at_line(file, start, "bone block has no `name` line")
                        })?;
                        if name == "root" || bones.iter().any(|b| b.name == name) {
                            return Err(ReadError::at_line(
                                file,
                                start,
                                format!("bone {name:?} is defined twice"),
                            ));
                        }
                        bones.push(Bone { name, dofs });
                    }
                    ("end", None) => {
                        return Err(ReadError::at_line(file, line, "`end` without `begin`"));
                    }
                    ("name", Some((_, name, _))) => {
                        let Some(n) = tok.get(1) else {
                            return Err(ReadError::at_line(file, line, "`name` without a name"));
                        };
                        *name = Some((*n).to_string());
                    }
                    ("dof", Some((_, _, dofs))) => {
                        if tok.len() < 2 {
                            return Err(ReadError::at_line(file, line, "`dof` line lists no DOF"));
                        }
                        *dofs = tok[1..].iter().map(|t| t.to_ascii_lowercase()).collect();
                    }
                    (_, None) => {
                        return Err(ReadError::at_line(
                            file,
                            line,
                            format!("{:?} outside a bone block (`begin … end`)", tok[0]),
                        ));
                    }
                    _ => {}
                },
                _ => {}
            }
        }
        if let Some((start, ..)) = block {
            return Err(ReadError::at_line(
                file,
                start,
                "bone block `begin` is not closed by `end`",
            ));
        }
        let Some(root) = root else {
            return Err(ReadError::in_file(
                file,
                "not an ASF skeleton: no `order` line in a `:root` section",
            ));
        };
        let mut all = vec![Bone {
            name: "root".into(),
            dofs: root,
        }];
        all.extend(bones);
        let mut offsets = Vec::with_capacity(all.len());
        let mut n = 0;
        for b in &all {
            offsets.push(n);
            n += b.dofs.len();
        }
        let by_name = all
            .iter()
            .enumerate()
            .map(|(i, b)| (b.name.clone(), i))
            .collect();
        Ok(Self {
            bones: all,
            offsets,
            by_name,
        })
    }

    /// The bones, root first, in ASF order.
    pub fn bones(&self) -> &[Bone] {
        &self.bones
    }

    /// Number of channels (the sum of the bones' DOF counts; 62 for the CMU skeleton).
    pub fn n_channels(&self) -> usize {
        self.bones.iter().map(|b| b.dofs.len()).sum()
    }

    /// Channel names `bone.dof`, in ASF order (root first).
    pub fn channels(&self) -> Vec<String> {
        self.bones
            .iter()
            .flat_map(|b| b.dofs.iter().map(move |d| format!("{}.{d}", b.name)))
            .collect()
    }

    /// Resolves a selection (`ltibia.rx`, or a bone name for all its DOFs) to channel indices
    /// and names. `file` names the skeleton in messages.
    ///
    /// # Errors
    /// An unknown bone, a bone without the requested DOF (or without any DOF), or a channel
    /// selected twice.
    pub fn resolve(
        &self,
        file: &str,
        selection: &[String],
    ) -> Result<(Vec<usize>, Vec<String>), ReadError> {
        let mut idx = Vec::new();
        let mut names = Vec::new();
        for s in selection {
            let (bone, dof) = match s.split_once('.') {
                Some((b, d)) => (b, Some(d.to_ascii_lowercase())),
                None => (s.as_str(), None),
            };
            let Some(&bi) = self.by_name.get(bone) else {
                let with_dofs: Vec<&str> = self
                    .bones
                    .iter()
                    .filter(|b| !b.dofs.is_empty())
                    .map(|b| b.name.as_str())
                    .collect();
                return Err(ReadError::in_file(
                    file,
                    format!(
                        "unknown joint {s:?}: the skeleton has no bone {bone:?}{} (bones with \
                         DOFs: {})",
                        super::did_you_mean(bone, with_dofs.iter().copied()),
                        with_dofs.join(", ")
                    ),
                ));
            };
            let b = &self.bones[bi];
            let dofs: Vec<usize> = match &dof {
                Some(d) => match b.dofs.iter().position(|x| x == d) {
                    Some(p) => vec![p],
                    None => {
                        return Err(ReadError::in_file(
                            file,
                            format!(
                                "bone {bone:?} has no DOF {d:?}{} (its DOFs: {})",
                                super::did_you_mean(d, b.dofs.iter().map(String::as_str)),
                                if b.dofs.is_empty() {
                                    "none".to_string()
                                } else {
                                    b.dofs.join(" ")
                                }
                            ),
                        ));
                    }
                },
                None if b.dofs.is_empty() => {
                    return Err(ReadError::in_file(
                        file,
                        format!("bone {bone:?} has no DOF (no `dof` line)"),
                    ));
                }
                None => (0..b.dofs.len()).collect(),
            };
            for p in dofs {
                let name = format!("{}.{}", b.name, b.dofs[p]);
                if names.contains(&name) {
                    return Err(ReadError::usage(format!(
                        "joint {name:?} is selected twice"
                    )));
                }
                idx.push(self.offsets[bi] + p);
                names.push(name);
            }
        }
        Ok((idx, names))
    }
}

/// An AMC motion: every channel of every complete frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// The number of the first frame, as written in the file.
    pub first_frame: i64,
    /// Channels per frame ([`Skeleton::n_channels`]).
    pub n_channels: usize,
    /// Values, frame-major (`frames × n_channels`), channels in [`Skeleton::channels`] order.
    pub values: Vec<f64>,
    /// The line of each frame's number.
    pub frame_lines: Vec<u64>,
    /// Warnings (an incomplete last frame that was dropped).
    pub warnings: Vec<String>,
}

impl Motion {
    /// Number of frames.
    pub fn n_frames(&self) -> usize {
        self.values.len().checked_div(self.n_channels).unwrap_or(0)
    }
}

struct Frame {
    number: i64,
    line: u64,
    values: Vec<f64>,
    seen: Vec<bool>,
}

impl Frame {
    fn missing<'a>(&self, skel: &'a Skeleton) -> Vec<&'a str> {
        skel.bones
            .iter()
            .zip(&self.seen)
            .filter(|(b, s)| !b.dofs.is_empty() && !**s)
            .map(|(b, _)| b.name.as_str())
            .collect()
    }
}

/// Parses an AMC motion held in memory against its skeleton (`file` names it in messages).
///
/// # Errors
/// Not text, a keyword line after the first frame, a bone line before the first frame, an
/// unknown bone, a bone twice in a frame, a wrong number of values, a value that is not a
/// finite number, frame numbers that are not consecutive, a frame (not the last) missing a
/// bone, and a file without a complete frame.
pub fn parse_amc(file: &str, bytes: &[u8], skeleton: &Skeleton) -> Result<Motion, ReadError> {
    let text = utf8(file, bytes)?;
    let nc = skeleton.n_channels();
    let mut motion = Motion {
        first_frame: 0,
        n_channels: nc,
        values: Vec::new(),
        frame_lines: Vec::new(),
        warnings: Vec::new(),
    };
    let mut current: Option<Frame> = None;
    let mut previous: Option<i64> = None;
    let finish = |frame: Frame, motion: &mut Motion| -> Result<(), ReadError> {
        let missing = frame.missing(skeleton);
        if !missing.is_empty() {
            return Err(ReadError::at_line(
                file,
                frame.line,
                format!(
                    "frame {} is missing bone(s) {} (a :FULLY-SPECIFIED frame lists every \
                     bone with DOFs)",
                    frame.number,
                    missing.join(", ")
                ),
            ));
        }
        if motion.frame_lines.is_empty() {
            motion.first_frame = frame.number;
        }
        motion.values.extend_from_slice(&frame.values);
        motion.frame_lines.push(frame.line);
        Ok(())
    };
    for (line, tok) in lines(text) {
        if tok[0].starts_with(':') {
            if previous.is_some() {
                return Err(ReadError::at_line(
                    file,
                    line,
                    format!("keyword {} after the first frame", tok[0]),
                ));
            }
            continue;
        }
        if tok.len() == 1
            && let Ok(number) = tok[0].parse::<i64>()
        {
            if let Some(prev) = previous
                && Some(number) != prev.checked_add(1)
            {
                return Err(ReadError::at_line(
                    file,
                    line,
                    format!(
                        "frame {number} follows frame {prev}; frame numbers must be \
                         consecutive"
                    ),
                ));
            }
            if let Some(frame) = current.take() {
                finish(frame, &mut motion)?;
            }
            previous = Some(number);
            current = Some(Frame {
                number,
                line,
                values: vec![0.0; nc],
                seen: vec![false; skeleton.bones.len()],
            });
            continue;
        }
        let Some(frame) = current.as_mut() else {
            return Err(ReadError::at_line(
                file,
                line,
                format!(
                    "{:?} before the first frame number (expected a line holding only the \
                     frame number)",
                    tok[0]
                ),
            ));
        };
        let name = tok[0];
        let Some(&bi) = skeleton.by_name.get(name) else {
            return Err(ReadError::at_line(
                file,
                line,
                format!("unknown bone {name:?} (not in the ASF skeleton)"),
            ));
        };
        let bone = &skeleton.bones[bi];
        if frame.seen[bi] {
            return Err(ReadError::at_line(
                file,
                line,
                format!("bone {name:?} appears twice in frame {}", frame.number),
            ));
        }
        let values = &tok[1..];
        if values.len() != bone.dofs.len() {
            return Err(ReadError::at_line(
                file,
                line,
                format!(
                    "bone {name:?} has {} values; the ASF gives it {} DOF(s) ({})",
                    values.len(),
                    bone.dofs.len(),
                    bone.dofs.join(" ")
                ),
            ));
        }
        for (i, v) in values.iter().enumerate() {
            let x: f64 = v.parse().map_err(|_| {
                ReadError::at_line(
                    file,
                    line,
                    format!("bone {name:?}, DOF {}: {v:?} is not a number", bone.dofs[i]),
                )
            })?;
            if !x.is_finite() {
                return Err(ReadError::at_line(
                    file,
                    line,
                    format!("bone {name:?}, DOF {}: {v} is not finite", bone.dofs[i]),
                ));
            }
            frame.values[skeleton.offsets[bi] + i] = x;
        }
        frame.seen[bi] = true;
    }
    if let Some(frame) = current.take() {
        let missing = frame.missing(skeleton);
        if missing.is_empty() {
            finish(frame, &mut motion)?;
        } else {
            motion.warnings.push(format!(
                "{file}:{}: the last frame ({}) is incomplete (missing {}): dropped",
                frame.line,
                frame.number,
                missing.join(", ")
            ));
        }
    }
    if motion.frame_lines.is_empty() {
        return Err(ReadError::in_file(
            file,
            "no complete frame (expected a frame number line followed by one line per bone)",
        ));
    }
    Ok(motion)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ASF: &str = "# comment\n:version 1.10\n:units\n  angle deg\n:root\n   order TX TY TZ RX RY RZ  \n   axis XYZ\n:bonedata\n  begin\n     id 1\n     name knee\n     axis 0 0 -1.90833e-014  XYZ\n    dof rx\n    limits (-10.0 170.0)\n  end\n  begin\n     name hip\n     dof ry rz\n     limits (-20.0 10.0)\n            (0.0 20.0)\n  end\n  begin\n     name hand\n  end\n:hierarchy\n  begin\n    root knee\n  end\n";

    fn skel() -> Skeleton {
        Skeleton::parse("s.asf", ASF.as_bytes()).unwrap()
    }

    #[test]
    fn skeleton_channels_follow_the_asf() {
        let s = skel();
        assert_eq!(
            s.channels(),
            [
                "root.tx", "root.ty", "root.tz", "root.rx", "root.ry", "root.rz", "knee.rx",
                "hip.ry", "hip.rz"
            ]
        );
        let (idx, names) = s
            .resolve("s.asf", &["hip".into(), "knee.rx".into()])
            .unwrap();
        assert_eq!(idx, [7, 8, 6]);
        assert_eq!(names, ["hip.ry", "hip.rz", "knee.rx"]);
        let e = s.resolve("s.asf", &["knee.rz".into()]).unwrap_err();
        assert!(e.message().contains("no DOF \"rz\" (its DOFs: rx)"), "{e}");
        assert!(s.resolve("s.asf", &["foot.rx".into()]).is_err());
        assert!(s.resolve("s.asf", &["hand".into()]).is_err());
        // a misspelt bone gets the closest one with DOFs
        let e = s.resolve("s.asf", &["kne.rx".into()]).unwrap_err();
        assert!(
            e.message()
                .contains("no bone \"kne\"; did you mean \"knee\"?"),
            "{e}"
        );
        let e = s.resolve("s.asf", &["Knee.rx".into()]).unwrap_err();
        assert!(e.message().contains("did you mean \"knee\"?"), "{e}");
    }

    #[test]
    fn amc_by_name_with_crlf_exponents_and_an_incomplete_last_frame() {
        let amc = ":FULLY-SPECIFIED\r\n:DEGREES\r\n10\r\nhip 1 2\r\nroot 1 2 3 4 5 6\r\nknee -1.9e-014\r\n11\r\nknee 7\r\nroot 0 0 0 0 0 0\r\nhip 3 4\r\n12\r\nroot 1 1 1 1 1 1\r\n";
        let m = parse_amc("m.amc", amc.as_bytes(), &skel()).unwrap();
        assert_eq!(m.first_frame, 10);
        assert_eq!(m.n_frames(), 2);
        assert_eq!(m.values[6], -1.9e-14);
        assert_eq!(&m.values[9 + 6..18], &[7.0, 3.0, 4.0]);
        assert_eq!(m.warnings.len(), 1);
        assert!(m.warnings[0].contains("last frame (12) is incomplete (missing knee, hip)"));
    }

    #[test]
    fn amc_errors_name_the_line() {
        let s = skel();
        let cases = [
            (
                "1\nroot 1 2 3 4 5 6\nhip 1 2\n2\nroot 1 2 3 4 5 6\nknee 1\nhip 1 2\n",
                "m.amc:1: frame 1 is missing bone(s) knee",
            ),
            (
                "1\nroot 1 2 3 4 5 6\nknee x\nhip 1 2\n",
                "m.amc:3: bone \"knee\", DOF rx: \"x\" is not a number",
            ),
            (
                "1\nroot 1 2 3 4 5 6\nknee 1 2\n",
                "m.amc:3: bone \"knee\" has 2 values",
            ),
            ("1\nfoot 1\n", "m.amc:2: unknown bone \"foot\""),
            ("knee 1\n", "m.amc:1: \"knee\" before the first frame"),
            (
                "1\nroot 1 2 3 4 5 6\nknee 1\nhip 1 2\n3\n",
                "m.amc:5: frame 3 follows frame 1",
            ),
            ("", "m.amc: no complete frame"),
        ];
        for (text, want) in cases {
            let e = parse_amc("m.amc", text.as_bytes(), &s).unwrap_err();
            assert!(e.message().starts_with(want), "{e} (wanted {want})");
        }
    }
}
