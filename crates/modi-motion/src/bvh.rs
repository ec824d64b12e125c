//! BVH: parsing ([`Bvh::parse`]), joint-space FK, conversion to the MoDi edge representation
//! ([`bvh_convert`] / [`bvh_to_motion`]), mapping onto a model skeleton ([`select_joints`]) and writing
//! ([`bvh_string`], [`write_bvh`]).
//!
//! Reading accepts 0..6 channels per joint in any order (position channels of any joint replace the matching
//! OFFSET component, as in the official `BVH.py`; rotation channels compose in the listed order,
//! `R = R_axis1(a1) · R_axis2(a2) · …`, degrees), End Sites (kept as zero-channel joints flagged `end_site`, named by
//! an `End Site #name: X` comment or `PARENT_end`), a UTF-8 byte order mark, LF / CRLF / CR-only line ends, any
//! whitespace in `Frame Time:`, `#` / `//` comments and blank lines, names with spaces. Malformed input (including
//! a joint or End Site without its OFFSET line) gives [`MotionError::Bvh`] with the file name and the 1-based line.
//!
//! Conversion loses nothing without saying so: by default every joint is kept in file order, the unit
//! ([`BvhUnit::guess`]) and up axis ([`BvhUp::guess`]) are guessed when not given, and the [`BvhReport`] says what
//! was guessed, dropped and how far any kept joint moved. [`bvh_string`] writes centimetres, which the unit guess
//! reads back at the same size for characters 0.4 to 2.7 m tall.
//!
//! Writing has two layouts: [`BvhLayout::Official`] reproduces the official MoDi export for the 20-joint Jasper
//! skeleton (spec §2.4: 6 zero-offset dummies `Parent_Child` at the branching joints, rotations moved to the
//! parents, leaves as `End Site #name: Leaf`, ZYX channels, root `Xposition Yposition Zposition Zrotation Yrotation
//! Xrotation`); [`BvhLayout::Generic`] writes any skeleton with dummies only where needed (see [`BranchMode`]) and
//! every joint kept as a JOINT (leaves get a short End Site). Frame Time = 1 / fps. Both are exact (dummies).

use crate::error::{MotionError, Result};
use crate::io::write_atomic;
use crate::motion::Motion;
use crate::pose::{Ground, RestPose};
use crate::rig::{BranchMode, Rig};
use crate::skeleton::Skeleton;
use glam::{DQuat, DVec3, EulerRot, Vec3};
use std::fmt::Write as _;
use std::path::Path;

/// One BVH channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Channel> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Channel::Xposition,
            "yposition" => Channel::Yposition,
            "zposition" => Channel::Zposition,
            "xrotation" => Channel::Xrotation,
            "yrotation" => Channel::Yrotation,
            "zrotation" => Channel::Zrotation,
            _ => return None,
        })
    }

    fn name(self) -> &'static str {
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

/// A joint (or End Site) of a BVH hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhJoint {
    /// Joint name (End Sites: the `#name:` comment or `PARENT_end`).
    pub name: String,
    /// Parent joint index (`None` for the root); parents come before children.
    pub parent: Option<usize>,
    /// OFFSET, file units.
    pub offset: DVec3,
    /// Channels in file order (empty for End Sites and zero-channel joints).
    pub channels: Vec<Channel>,
    /// Index of this joint's first value in a frame row.
    pub first_value: usize,
    /// True for an End Site.
    pub end_site: bool,
    /// True for an End Site named by an `End Site #name: X` comment (the official MoDi layout's Head, hands and
    /// feet): [`bvh_to_motion`] keeps these as joints; other End Sites (named `PARENT_end`) are not joints.
    pub named: bool,
    /// 1-based line of the JOINT / ROOT / End Site keyword.
    pub line: usize,
}

/// A parsed BVH file.
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// Joints in file order (depth first), End Sites included.
    pub joints: Vec<BvhJoint>,
    /// Number of frames.
    pub frames: usize,
    /// Seconds per frame.
    pub frame_time: f64,
    /// Channel values, frame-major `(frames, values_per_frame)`: positions in file units, rotations in degrees.
    pub values: Vec<f64>,
    /// Number of channel values per frame.
    pub values_per_frame: usize,
}

struct Tok<'a> {
    text: &'a str,
    line: usize,
}

/// Largest BVH file `Bvh::read` accepts (checked from the file's size before reading; long mocap takes are tens of
/// MB).
pub const MAX_BVH_FILE_BYTES: u64 = 1 << 30;

/// Most joints (End Sites included) a BVH file may have: real skeletons have tens to a few hundred; a chain of
/// 100 000 joints once kept the importer busy for minutes (work that grows faster than the joint count).
pub const MAX_BVH_JOINTS: usize = 4096;

/// An input token for an error message: quoted, cut to 40 characters (a 10 MB token must not be echoed whole).
fn shown(token: &str) -> String {
    const MAX: usize = 40;
    match token.char_indices().nth(MAX) {
        None => format!("{token:?}"),
        Some((cut, _)) => format!("{:?}… ({} bytes)", &token[..cut], token.len()),
    }
}

impl Bvh {
    /// Read and parse a BVH file (at most `MAX_BVH_FILE_BYTES`, a regular file); errors name the file and line.
    pub fn read(path: &Path) -> Result<Bvh> {
        let bytes = crate::io::read_input(path, MAX_BVH_FILE_BYTES)?;
        let text = String::from_utf8_lossy(&bytes);
        Bvh::parse(&text, &path.display().to_string())
    }

    /// Parse BVH text; `file` is used in error messages. A leading UTF-8 byte order mark is skipped; lines may end
    /// in LF, CRLF or CR alone.
    pub fn parse(text: &str, file: &str) -> Result<Bvh> {
        let err = |line: usize, msg: String| MotionError::Bvh { file: file.to_string(), line, msg };
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        // split lines, strip comments, keep `#name:` comments of End Sites
        let lines: Vec<(&str, &str)> = split_lines(text)
            .into_iter()
            .map(|l| {
                let cut = [l.find('#'), l.find("//")].into_iter().flatten().min();
                match cut {
                    Some(c) => (&l[..c], &l[c..]),
                    None => (l, ""),
                }
            })
            .collect();
        let mut toks: Vec<Tok> = Vec::new();
        let mut motion_line = None;
        for (i, (code, _)) in lines.iter().enumerate() {
            let first = code.split_whitespace().next();
            if first.is_some_and(|f| f.eq_ignore_ascii_case("MOTION")) {
                motion_line = Some(i);
                break;
            }
            for t in code.split_whitespace() {
                // braces glued to words ("Hips{") become their own tokens
                let mut rest = t;
                while !rest.is_empty() {
                    if let Some(p) = rest.find(['{', '}']) {
                        if p > 0 {
                            toks.push(Tok { text: &rest[..p], line: i + 1 });
                        }
                        toks.push(Tok { text: &rest[p..p + 1], line: i + 1 });
                        rest = &rest[p + 1..];
                    } else {
                        toks.push(Tok { text: rest, line: i + 1 });
                        rest = "";
                    }
                }
            }
        }
        let Some(motion_line) = motion_line else {
            return Err(err(0, "no MOTION section".into()));
        };
        let mut pos = 0usize;
        let eof_line = motion_line + 1;
        let next = |pos: &mut usize| -> Result<&Tok> {
            let t = toks.get(*pos).ok_or_else(|| err(eof_line, "unexpected MOTION: hierarchy not finished".into()))?;
            *pos += 1;
            Ok(t)
        };
        let first = next(&mut pos)?;
        if !first.text.eq_ignore_ascii_case("HIERARCHY") {
            return Err(err(first.line, format!("expected HIERARCHY, found {}", shown(first.text))));
        }
        let mut joints: Vec<BvhJoint> = Vec::new();
        // whether each joint had its OFFSET line (a missing one is an error, never a silent zero)
        let mut has_offset: Vec<bool> = Vec::new();
        let mut values_per_frame = 0usize;
        // stack of open joints
        let mut stack: Vec<usize> = Vec::new();
        let mut expect_root = true;
        while let Some(t) = toks.get(pos) {
            pos += 1;
            let kw = t.text;
            if kw.eq_ignore_ascii_case("ROOT") || kw.eq_ignore_ascii_case("JOINT") {
                let is_root = kw.eq_ignore_ascii_case("ROOT");
                if is_root && !expect_root {
                    return Err(err(t.line, "a second ROOT is not supported".into()));
                }
                if !is_root && stack.is_empty() {
                    return Err(err(t.line, "JOINT outside of a ROOT".into()));
                }
                expect_root = false;
                let line = t.line;
                let mut name_parts = Vec::new();
                while let Some(n) = toks.get(pos) {
                    if n.line != line || n.text == "{" || n.text == "}" {
                        break;
                    }
                    name_parts.push(n.text);
                    pos += 1;
                }
                if name_parts.is_empty() {
                    return Err(err(line, format!("{kw} without a name")));
                }
                let name = name_parts.join(" ");
                if joints.len() >= MAX_BVH_JOINTS {
                    return Err(err(line, format!("more than {MAX_BVH_JOINTS} joints (End Sites included); not a skeleton this importer takes")));
                }
                let parent = stack.last().copied();
                if let Some(p) = parent
                    && joints[p].end_site
                {
                    return Err(err(line, "a joint inside an End Site".into()));
                }
                let open = next(&mut pos)?;
                if open.text != "{" {
                    return Err(err(open.line, format!("expected '{{' after {kw} {name}, found {}", shown(open.text))));
                }
                joints.push(BvhJoint {
                    name,
                    parent,
                    offset: DVec3::ZERO,
                    channels: Vec::new(),
                    first_value: values_per_frame,
                    end_site: false,
                    named: false,
                    line,
                });
                has_offset.push(false);
                stack.push(joints.len() - 1);
            } else if kw.eq_ignore_ascii_case("End") {
                let line = t.line;
                let site = next(&mut pos)?;
                if !site.text.eq_ignore_ascii_case("Site") {
                    return Err(err(site.line, format!("expected 'Site' after 'End', found {}", shown(site.text))));
                }
                let Some(&parent) = stack.last() else {
                    return Err(err(line, "End Site outside of a joint".into()));
                };
                if joints.len() >= MAX_BVH_JOINTS {
                    return Err(err(line, format!("more than {MAX_BVH_JOINTS} joints (End Sites included); not a skeleton this importer takes")));
                }
                let comment = lines[line - 1].1.trim_start_matches(['#', '/']).trim();
                let (name, named) = match comment.strip_prefix("name:") {
                    Some(n) if !n.trim().is_empty() => (n.trim().to_string(), true),
                    _ => (format!("{}_end", joints[parent].name), false),
                };
                let open = next(&mut pos)?;
                if open.text != "{" {
                    return Err(err(open.line, format!("expected '{{' after End Site, found {}", shown(open.text))));
                }
                joints.push(BvhJoint {
                    name,
                    parent: Some(parent),
                    offset: DVec3::ZERO,
                    channels: Vec::new(),
                    first_value: values_per_frame,
                    end_site: true,
                    named,
                    line,
                });
                has_offset.push(false);
                stack.push(joints.len() - 1);
            } else if kw.eq_ignore_ascii_case("OFFSET") {
                let Some(&j) = stack.last() else {
                    return Err(err(t.line, "OFFSET outside of a joint".into()));
                };
                if has_offset[j] {
                    return Err(err(t.line, format!("{} has a second OFFSET", joint_label(&joints[j]))));
                }
                has_offset[j] = true;
                let mut o = [0.0f64; 3];
                for v in o.iter_mut() {
                    let n = next(&mut pos)?;
                    *v = parse_num(n.text).ok_or_else(|| err(n.line, format!("OFFSET value {} is not a number", shown(n.text))))?;
                }
                joints[j].offset = DVec3::from_array(o);
            } else if kw.eq_ignore_ascii_case("CHANNELS") {
                let Some(&j) = stack.last() else {
                    return Err(err(t.line, "CHANNELS outside of a joint".into()));
                };
                if joints[j].end_site {
                    return Err(err(t.line, "CHANNELS inside an End Site".into()));
                }
                let n = next(&mut pos)?;
                let count: usize = n.text.parse().map_err(|_| err(n.line, format!("channel count {} is not an integer", shown(n.text))))?;
                if count > 6 {
                    return Err(err(n.line, format!("{count} channels: at most 6 are supported")));
                }
                let mut chans = Vec::with_capacity(count);
                for _ in 0..count {
                    let c = next(&mut pos)?;
                    let ch = Channel::parse(c.text)
                        .ok_or_else(|| err(c.line, format!("unknown channel name {} (expected X/Y/Z position/rotation)", shown(c.text))))?;
                    if chans.contains(&ch) {
                        return Err(err(c.line, format!("channel {} listed twice", ch.name())));
                    }
                    chans.push(ch);
                }
                joints[j].first_value = values_per_frame;
                values_per_frame += count;
                joints[j].channels = chans;
            } else if kw == "}" {
                let Some(j) = stack.pop() else {
                    return Err(err(t.line, "unbalanced '}'".into()));
                };
                if !has_offset[j] {
                    return Err(err(t.line, format!("{} has no OFFSET", joint_label(&joints[j]))));
                }
            } else {
                return Err(err(t.line, format!("unexpected {} in HIERARCHY", shown(kw))));
            }
        }
        if let Some(&open) = stack.last() {
            return Err(err(eof_line, format!("joint {:?} (line {}) is not closed before MOTION", joints[open].name, joints[open].line)));
        }
        if joints.is_empty() {
            return Err(err(eof_line, "no ROOT joint".into()));
        }
        // MOTION section
        let mut li = motion_line + 1;
        let mut header = |key: &str| -> Result<(String, usize)> {
            while li < lines.len() && lines[li].0.trim().is_empty() {
                li += 1;
            }
            if li >= lines.len() {
                return Err(err(li, format!("missing '{key}' line")));
            }
            let l = lines[li].0.trim();
            let line = li + 1;
            li += 1;
            match strip_keyword(l, key) {
                Some(rest) => Ok((rest.trim().to_string(), line)),
                None => Err(err(line, format!("expected '{key}', found {}", shown(l)))),
            }
        };
        let (f, fl) = header("Frames:")?;
        let frames: usize = f.parse().map_err(|_| err(fl, format!("frame count {} is not an integer", shown(&f))))?;
        let (ft, ftl) = header("Frame Time:")?;
        let frame_time = parse_num(&ft).ok_or_else(|| err(ftl, format!("frame time {} is not a number", shown(&ft))))?;
        if !(frame_time > 0.0 && frame_time.is_finite()) {
            return Err(err(ftl, format!("frame time must be > 0, found {frame_time}")));
        }
        // capacity from the rows actually present, never from the header's count alone (`Frames: 1000000000`)
        let rows_present = lines.len().saturating_sub(li);
        let mut values = Vec::with_capacity(frames.min(rows_present).saturating_mul(values_per_frame));
        let mut rows = 0usize;
        while li < lines.len() {
            let l = lines[li].0.trim();
            let line = li + 1;
            li += 1;
            if l.is_empty() {
                continue;
            }
            if rows == frames {
                return Err(err(line, format!("more frame rows than 'Frames: {frames}'")));
            }
            let before = values.len();
            for (k, v) in l.split_whitespace().enumerate() {
                let x = parse_num(v).ok_or_else(|| err(line, format!("value {} ({}) is not a number", k + 1, shown(v))))?;
                if !x.is_finite() {
                    return Err(err(line, format!("value {} ({}) is not finite", k + 1, shown(v))));
                }
                values.push(x);
            }
            let n = values.len() - before;
            if n != values_per_frame {
                return Err(err(line, format!("frame row has {n} values, the hierarchy has {values_per_frame} channels")));
            }
            rows += 1;
        }
        if rows != frames {
            return Err(err(lines.len(), format!("'Frames: {frames}' but {rows} frame rows")));
        }
        Ok(Bvh { joints, frames, frame_time, values, values_per_frame })
    }

    /// Index of the joint (or End Site) called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Local translation (file units) and rotation of joint `j` at frame `t`.
    pub fn local(&self, j: usize, t: usize) -> (DVec3, DQuat) {
        let jt = &self.joints[j];
        let row = &self.values[t * self.values_per_frame..(t + 1) * self.values_per_frame];
        let mut tr = jt.offset;
        let mut q = DQuat::IDENTITY;
        for (k, ch) in jt.channels.iter().enumerate() {
            let v = row[jt.first_value + k];
            match ch {
                Channel::Xposition => tr.x = v,
                Channel::Yposition => tr.y = v,
                Channel::Zposition => tr.z = v,
                Channel::Xrotation => q *= DQuat::from_rotation_x(v.to_radians()),
                Channel::Yrotation => q *= DQuat::from_rotation_y(v.to_radians()),
                Channel::Zrotation => q *= DQuat::from_rotation_z(v.to_radians()),
            }
        }
        (tr, q)
    }

    /// Joint-space FK of frame `t`: world positions (file units) and world rotations of every joint.
    pub fn world(&self, t: usize) -> (Vec<DVec3>, Vec<DQuat>) {
        let n = self.joints.len();
        let mut p = vec![DVec3::ZERO; n];
        let mut r = vec![DQuat::IDENTITY; n];
        for j in 0..n {
            let (tr, q) = self.local(j, t);
            match self.joints[j].parent {
                None => {
                    p[j] = tr;
                    r[j] = q;
                }
                Some(par) => {
                    p[j] = p[par] + r[par] * tr;
                    r[j] = r[par] * q;
                }
            }
        }
        (p, r)
    }

    /// Largest deviation (file units, any axis, any frame) of joint `j`'s position channels from its OFFSET.
    pub fn position_channel_deviation(&self, j: usize) -> f64 {
        let jt = &self.joints[j];
        let mut dev = 0.0f64;
        for (k, ch) in jt.channels.iter().enumerate() {
            let axis = match ch {
                Channel::Xposition => 0,
                Channel::Yposition => 1,
                Channel::Zposition => 2,
                _ => continue,
            };
            for t in 0..self.frames {
                dev = dev.max((self.values[t * self.values_per_frame + jt.first_value + k] - jt.offset[axis]).abs());
            }
        }
        dev
    }

    /// Frames per second (1 / frame_time).
    pub fn fps(&self) -> f64 {
        1.0 / self.frame_time
    }
}

fn parse_num(s: &str) -> Option<f64> {
    s.parse::<f64>().ok()
}

/// Lines of `text` split at LF, CRLF and lone CR (the terminators are not part of the lines).
fn split_lines(text: &str) -> Vec<&str> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let (mut start, mut i) = (0usize, 0usize);
    while i < b.len() {
        match b[i] {
            b'\n' => {
                out.push(&text[start..i]);
                i += 1;
                start = i;
            }
            b'\r' => {
                out.push(&text[start..i]);
                i += if b.get(i + 1) == Some(&b'\n') { 2 } else { 1 };
                start = i;
            }
            _ => i += 1,
        }
    }
    out.push(&text[start..]);
    out
}

/// The rest of `line` after the keyword `key` (e.g. `"Frame Time:"`), matched case-insensitively with any
/// whitespace (spaces, tabs, none) between its words and before the colon; `None` if the line does not start so.
fn strip_keyword<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    let mut rest = line;
    for w in key.trim_end_matches(':').split_whitespace() {
        rest = rest.trim_start();
        let head = rest.get(..w.len())?;
        if !head.eq_ignore_ascii_case(w) {
            return None;
        }
        rest = &rest[w.len()..];
    }
    rest.trim_start().strip_prefix(':')
}

/// `joint "X" (line N)` / `End Site "X" (line N)`, for messages.
fn joint_label(j: &BvhJoint) -> String {
    let kind = if j.end_site { "End Site" } else { "joint" };
    format!("{kind} {:?} (line {})", j.name, j.line)
}

/// Metres per unit of the CMU motion-capture database's BVH conversions.
pub const CMU_UNIT_M: f64 = 0.056444;

/// Sizes (the rest pose's largest extent, metres) that [`BvhUnit::guess`] takes as a plausible humanoid.
pub const HUMANOID_SIZE_M: std::ops::RangeInclusive<f64> = 0.4..=2.7;

/// The length unit of a BVH file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BvhUnit {
    /// Metres.
    Metres,
    /// Centimetres (what [`bvh_string`] writes by default, and most tools).
    Centimetres,
    /// Millimetres.
    Millimetres,
    /// Inches (never guessed: pass it explicitly).
    Inches,
    /// Metres per file unit.
    Custom(f64),
    /// Guess for a humanoid, see [`BvhUnit::guess`].
    AutoHumanoid,
}

impl BvhUnit {
    /// Metres per file unit for `bvh` (the guess for [`BvhUnit::AutoHumanoid`]).
    pub fn metres_per_unit(self, bvh: &Bvh) -> f64 {
        self.resolve(bvh).metres()
    }

    /// The concrete unit: [`BvhUnit::guess`] for `AutoHumanoid`, `self` otherwise.
    pub fn resolve(self, bvh: &Bvh) -> BvhUnit {
        match self {
            BvhUnit::AutoHumanoid => BvhUnit::guess(bvh),
            u => u,
        }
    }

    fn metres(self) -> f64 {
        match self {
            BvhUnit::Metres => 1.0,
            BvhUnit::Centimetres => 0.01,
            BvhUnit::Millimetres => 0.001,
            BvhUnit::Inches => 0.0254,
            BvhUnit::Custom(s) => s,
            BvhUnit::AutoHumanoid => f64::NAN,
        }
    }

    /// The rest pose's (OFFSETs only, End Sites included) largest bounding-box extent, file units.
    pub fn rest_extent(bvh: &Bvh) -> f64 {
        extent(&rest_positions(bvh)).max_element().max(1e-9)
    }

    /// The unit of a humanoid BVH, from the rest pose's largest extent `s` ([`BvhUnit::rest_extent`]):
    /// 1. the first of metres, centimetres, millimetres that makes `s` a plausible humanoid size
    ///    ([`HUMANOID_SIZE_M`], 0.4 to 2.7 m) — these three ranges do not overlap, and the centimetre range
    ///    (40 to 270 units) holds everything [`bvh_string`] writes for a 0.4 to 2.7 m character, so such files
    ///    read back at the size they were written;
    /// 2. otherwise the one among m, cm, mm, inch and the CMU unit ([`CMU_UNIT_M`]) that makes `s` closest to
    ///    1.7 m (log scale; CMU files, about 25 units, get the CMU unit).
    ///
    /// Inches are never chosen: an inch file of an adult (60 to 75 units) is indistinguishable from a centimetre
    /// file of a child-sized character, and centimetres win; read such files with [`BvhUnit::Inches`].
    pub fn guess(bvh: &Bvh) -> BvhUnit {
        let s = BvhUnit::rest_extent(bvh);
        for u in [BvhUnit::Metres, BvhUnit::Centimetres, BvhUnit::Millimetres] {
            if HUMANOID_SIZE_M.contains(&(s * u.metres())) {
                return u;
            }
        }
        [BvhUnit::Metres, BvhUnit::Centimetres, BvhUnit::Millimetres, BvhUnit::Inches, BvhUnit::Custom(CMU_UNIT_M)]
            .into_iter()
            .min_by(|a, b| (s * a.metres() / 1.7).ln().abs().total_cmp(&(s * b.metres() / 1.7).ln().abs()))
            .unwrap_or(BvhUnit::Centimetres)
    }

    /// Short name for messages: `m`, `cm`, `mm`, `in`, `CMU unit (0.056444 m)`, `0.5 m`, `auto`.
    pub fn label(self) -> String {
        match self {
            BvhUnit::Metres => "m".into(),
            BvhUnit::Centimetres => "cm".into(),
            BvhUnit::Millimetres => "mm".into(),
            BvhUnit::Inches => "in".into(),
            BvhUnit::Custom(s) if s == CMU_UNIT_M => format!("CMU unit ({CMU_UNIT_M} m)"),
            BvhUnit::Custom(s) => format!("{s} m"),
            BvhUnit::AutoHumanoid => "auto".into(),
        }
    }
}

/// The up axis of a BVH file. The result of [`bvh_to_motion`] is always +Y up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BvhUp {
    /// Guess, see [`BvhUp::guess`].
    #[default]
    Auto,
    /// +Y up (most BVH files, and the result's convention): nothing is rotated.
    Y,
    /// +Z up (e.g. 3ds Max / Blender-style exports): the kept root's world rotation and position are rotated by
    /// −90° about X, file `(x, y, z)` → `(x, z, −y)`, so +Z becomes +Y and a character that faces −Y in the file
    /// (the Z-up front) faces +Z. Every world position of the result is exactly the file's, rotated so.
    Z,
}

impl BvhUp {
    /// The concrete axis: [`BvhUp::guess`] for `Auto`, `self` otherwise.
    pub fn resolve(self, bvh: &Bvh) -> BvhUp {
        match self {
            BvhUp::Auto => BvhUp::guess(bvh),
            u => u,
        }
    }

    /// The guessed axis, see [`BvhUp::guess_explained`].
    pub fn guess(bvh: &Bvh) -> BvhUp {
        BvhUp::guess_explained(bvh).0
    }

    /// The guess with its evidence: `(axis, (extent along Y, extent along Z) in file units, from_rest_pose)`.
    /// 1. The rest pose (OFFSETs only, End Sites included): `Z` when it extends more than 1.5× further along Z
    ///    than along Y, `Y` when more than 1.5× further along Y than along Z (a standing figure is taller than it
    ///    is deep; a motion cannot fool this, and every file [`bvh_string`] writes from a Y-up skeleton reads back
    ///    as `Y`).
    /// 2. Otherwise (a rest pose whose bones point sideways, e.g. Bandai's along +X) the animated frames
    ///    ([`BvhUp::frame_extents`]): `Z` when the joints extend further along Z than along Y, else `Y`.
    ///
    /// Ties give `Y`. Figures lying down in the file fool it: pass the axis explicitly for those.
    pub fn guess_explained(bvh: &Bvh) -> (BvhUp, (f64, f64), bool) {
        let r = extent(&rest_positions(bvh));
        if r.z > 1.5 * r.y {
            return (BvhUp::Z, (r.y, r.z), true);
        }
        if r.y > 1.5 * r.z {
            return (BvhUp::Y, (r.y, r.z), true);
        }
        let (y, z) = BvhUp::frame_extents(bvh);
        (if z > y { BvhUp::Z } else { BvhUp::Y }, (y, z), false)
    }

    /// Median over up to 33 evenly spaced frames (the rest pose when there are none) of the joints' (End Sites
    /// included) extent along the file's Y and along its Z axis, file units: `(along Y, along Z)`.
    pub fn frame_extents(bvh: &Bvh) -> (f64, f64) {
        if bvh.frames == 0 {
            let e = extent(&rest_positions(bvh));
            return (e.y, e.z);
        }
        let k = bvh.frames.min(33);
        let (mut ys, mut zs) = (Vec::with_capacity(k), Vec::with_capacity(k));
        for i in 0..k {
            let t = if k == 1 { 0 } else { i * (bvh.frames - 1) / (k - 1) };
            let e = extent(&bvh.world(t).0);
            ys.push(e.y);
            zs.push(e.z);
        }
        ys.sort_by(f64::total_cmp);
        zs.sort_by(f64::total_cmp);
        (ys[k / 2], zs[k / 2])
    }

    /// Rotation from file coordinates to +Y up.
    pub fn to_y_up(self) -> DQuat {
        match self {
            BvhUp::Z => DQuat::from_rotation_x(-std::f64::consts::FRAC_PI_2),
            _ => DQuat::IDENTITY,
        }
    }

    /// `auto`, `Y`, `Z`.
    pub fn label(self) -> &'static str {
        match self {
            BvhUp::Auto => "auto",
            BvhUp::Y => "Y",
            BvhUp::Z => "Z",
        }
    }
}

/// Rest-pose positions (OFFSETs only) of every joint and End Site, file units.
fn rest_positions(bvh: &Bvh) -> Vec<DVec3> {
    let mut p = vec![DVec3::ZERO; bvh.joints.len()];
    for (j, jt) in bvh.joints.iter().enumerate() {
        p[j] = jt.parent.map(|q| p[q]).unwrap_or(DVec3::ZERO) + jt.offset;
    }
    p
}

/// Bounding-box size of `p` (zero when empty).
fn extent(p: &[DVec3]) -> DVec3 {
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for q in p {
        lo = lo.min(*q);
        hi = hi.max(*q);
    }
    if p.is_empty() { DVec3::ZERO } else { hi - lo }
}

/// Position channels of non-root joints may deviate this much from the OFFSET (metres) before
/// [`bvh_to_motion`] refuses them.
pub const POSITION_CHANNEL_TOL_M: f64 = 1e-4;

/// A conversion is lossless ([`BvhReport::is_lossless`]) when no kept joint moves more than this (metres).
pub const LOSSLESS_TOL_M: f64 = 1e-5;

/// Options of [`bvh_to_motion`].
#[derive(Clone, Debug)]
pub struct BvhImportOptions {
    /// Length unit of the file (default [`BvhUnit::AutoHumanoid`]).
    pub unit: BvhUnit,
    /// Up axis of the file (default [`BvhUp::Auto`]); the result is +Y up.
    pub up: BvhUp,
    /// Joints to keep, by name (End Site names allowed): the mapping onto a model skeleton, see [`select_joints`].
    /// The result has the joints in the order of this list (parents before children, e.g. a model's entity
    /// order); the first one is the root and must be an ancestor of all others.
    ///
    /// `None` (the default) = every joint of the file in file order: every ROOT / JOINT and every End Site named
    /// by a `#name:` comment (the official MoDi layout's Head, hands and feet); other End Sites are not joints.
    /// One exception, reported in [`BvhReport::ground_projection_roots`]: a root whose single child has animated
    /// position channels (a ground projection like Bandai's `joint_Root`) is dropped, repeatedly, because only the
    /// root may move in the edge representation; its transform is composed into the new root, so every kept
    /// joint stays exact, but the dropped root's own trajectory is not kept.
    pub joints: Option<Vec<String>>,
    /// Names of the foot joints (must be kept); their contact labels use the official heuristic (spec §2.1).
    pub feet: Vec<String>,
    /// Frame rate of the result; `None` = 1 / Frame Time.
    pub fps: Option<f32>,
}

impl Default for BvhImportOptions {
    fn default() -> Self {
        BvhImportOptions { unit: BvhUnit::AutoHumanoid, up: BvhUp::Auto, joints: None, feet: Vec::new(), fps: None }
    }
}

/// What a BVH conversion did ([`bvh_convert`], [`select_joints`]): the unit and up axis used, and which of the
/// file's joints the result leaves out and what that costs.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhReport {
    /// The unit used (never `AutoHumanoid`).
    pub unit: BvhUnit,
    /// Metres per file unit.
    pub metres_per_unit: f64,
    /// True when the unit was guessed ([`BvhUnit::AutoHumanoid`]).
    pub unit_guessed: bool,
    /// The rest pose's largest extent in metres (the unit guess's input, [`BvhUnit::rest_extent`]).
    pub rest_extent_m: f64,
    /// The up axis of the file (never `Auto`).
    pub up: BvhUp,
    /// True when the up axis was guessed ([`BvhUp::Auto`]).
    pub up_guessed: bool,
    /// Extent of the joints along the file's Y and Z axes, metres: the up guess's evidence
    /// ([`BvhUp::guess_explained`]), of the rest pose when `up_from_rest_pose`, else of the animated frames.
    pub extent_yz_m: (f64, f64),
    /// True when the rest pose decided the up axis.
    pub up_from_rest_pose: bool,
    /// The joints of the file (ROOT / JOINT and `#name:` End Sites), file order.
    pub file_joints: Vec<String>,
    /// The joints of the result, in its order.
    pub kept: Vec<String>,
    /// Joints of the file that are not in the result, file order.
    pub dropped: Vec<String>,
    /// Of `dropped`, the roots dropped as ground projections (see [`BvhImportOptions::joints`]).
    pub ground_projection_roots: Vec<String>,
    /// Of `dropped`, those whose position the result does not give: every dropped joint except those at a zero
    /// OFFSET (and without moving position channels) from a kept joint, whose position is that joint's.
    pub lost: Vec<String>,
    /// True when the kept joints are not in file order.
    pub reordered: bool,
    /// Largest distance, over all frames and kept joints, between the result's FK position (f64 FK of the stored
    /// values) and the file's own world position ([`Bvh::world`], in metres and +Y up), metres. The full
    /// conversion gives float rounding here; selections that drop rotating joints with non-zero OFFSETs give
    /// more (the dropped bones are straightened).
    pub max_position_change_m: f64,
    /// The kept joint where `max_position_change_m` occurs.
    pub worst_joint: String,
}

impl BvhReport {
    /// True when the result gives every joint of the file: nothing `lost` and no kept joint moved more than
    /// [`LOSSLESS_TOL_M`] (dropped joints are zero-offset dummies, e.g. the official layout's `Spine2_Neck`).
    pub fn is_lossless(&self) -> bool {
        self.lost.is_empty() && self.max_position_change_m <= LOSSLESS_TOL_M
    }

    /// What was done, one line each, for users (each line starts with `file: `): the guessed unit and up axis,
    /// the up rotation, dropped roots and joints with their cost.
    pub fn messages(&self, file: &str) -> Vec<String> {
        let mut out = Vec::new();
        if self.unit_guessed {
            out.push(format!("{file}: unit auto -> {} (rest-pose extent {:.2} m)", self.unit.label(), self.rest_extent_m));
        }
        let (sy, sz) = self.extent_yz_m;
        let rotated = if self.up == BvhUp::Z { ", rotated -90° about X to +Y up" } else { "" };
        if self.up_guessed {
            let what = if self.up_from_rest_pose { "rest pose" } else { "animated joints (median)" };
            out.push(format!("{file}: up auto -> {} ({what} {sy:.2} m along Y, {sz:.2} m along Z){rotated}", self.up.label()));
        } else if self.up == BvhUp::Z {
            out.push(format!("{file}: up Z{rotated}"));
        }
        for r in &self.ground_projection_roots {
            out.push(format!(
                "{file}: dropped the ground-projection root {r:?}: its motion is composed into {:?} (kept joints exact), its own trajectory is not kept",
                self.kept.first().map(String::as_str).unwrap_or("")
            ));
        }
        let others: Vec<&String> = self.dropped.iter().filter(|d| !self.ground_projection_roots.contains(d)).collect();
        if !others.is_empty() {
            out.push(format!(
                "{file}: kept {} of {} joints{}; dropped {}: {}",
                self.kept.len(),
                self.file_joints.len(),
                if self.reordered { " (reordered)" } else { "" },
                others.len(),
                name_list(&others)
            ));
            let lost: Vec<&String> = self.lost.iter().filter(|d| !self.ground_projection_roots.contains(d)).collect();
            if lost.is_empty() {
                out.push(format!("{file}: the dropped joints are zero-offset dummies: no position is lost"));
            } else {
                out.push(format!("{file}: positions of {} dropped joint(s) are lost: {}", lost.len(), name_list(&lost)));
            }
        }
        if !self.dropped.is_empty() {
            out.push(format!("{file}: max position change of the kept joints {:.2e} m (at {:?})", self.max_position_change_m, self.worst_joint));
        }
        out
    }
}

/// `a, b, c` (at most 12 names, then `… (N more)`).
fn name_list(names: &[&String]) -> String {
    let mut s: Vec<String> = names.iter().take(12).map(|n| n.to_string()).collect();
    if names.len() > 12 {
        s.push(format!("… ({} more)", names.len() - 12));
    }
    s.join(", ")
}

/// A BVH converted to the edge representation, with the report of what the conversion did.
#[derive(Clone, Debug)]
pub struct BvhConversion {
    /// The kept joints.
    pub skeleton: Skeleton,
    /// The motion, metres, +Y up.
    pub motion: Motion,
    /// Unit, up axis, dropped joints and their cost.
    pub report: BvhReport,
}

/// [`bvh_convert`] without the report.
pub fn bvh_to_motion(bvh: &Bvh, opts: &BvhImportOptions) -> Result<(Skeleton, Motion)> {
    bvh_convert(bvh, opts).map(|c| (c.skeleton, c.motion))
}

/// Map a BVH onto a model skeleton: keep only the joints `names` (End Site names allowed), in that order (parents
/// before children; the first is the root), as [`bvh_convert`] with `opts.joints = Some(names)`. The report says
/// which joints were dropped, which of them lose their positions and how far the kept joints move against the
/// file (dropping a rotating joint with a non-zero OFFSET straightens that bone). Zero-offset dummies (the
/// official layout's `Spine2_Neck`, the writer's `Parent_Child` joints) drop without loss.
pub fn select_joints(bvh: &Bvh, names: &[String], opts: &BvhImportOptions) -> Result<(Skeleton, Motion, BvhReport)> {
    let opts = BvhImportOptions { joints: Some(names.to_vec()), ..opts.clone() };
    bvh_convert(bvh, &opts).map(|c| (c.skeleton, c.motion, c.report))
}

/// Convert a BVH to a skeleton and a motion in the MoDi edge representation (what the trainer's dataset uses),
/// with a [`BvhReport`]:
/// - joints: see [`BvhImportOptions::joints`] (default: every joint, file order);
/// - skeleton: offset of a kept joint = sum of the OFFSETs from its nearest kept ancestor (exclusive) down to it,
///   metres, in the file's axes; position channels of kept non-root joints must equal their OFFSET (within
///   [`POSITION_CHANNEL_TOL_M`], else an error);
/// - rotation 0 = `U ·` world rotation of the kept root, where `U` is [`BvhUp::to_y_up`]; rotation of kept joint
///   `c` = `world_from_edge(parent'(c))^-1 · world(bvh_parent(c))`, i.e. the local rotation of `c`'s parent joint
///   with the rotations of dropped joints in between composed in (identity for bones hanging directly under the
///   root);
/// - root positions: `U ·` the kept root's world position in metres (all position channels of it and its
///   ancestors);
/// - quaternion signs: `w >= 0` in the first frame, then `dot(q(t), q(t-1)) >= 0` (as `python/modi_py/dataset.py`);
/// - contacts: the official heuristic (contact unless the foot moved ≥ 0.05 × its bone length between frames
///   `t-1` and `t+1`; first and last frame in contact).
///
/// Exact (FK of the result = `U ·` the file's joint positions) when the dropped joints between kept ones have
/// zero OFFSET (dummies) or no rotation; [`BvhReport::max_position_change_m`] measures it.
pub fn bvh_convert(bvh: &Bvh, opts: &BvhImportOptions) -> Result<BvhConversion> {
    let unit_kind = opts.unit.resolve(bvh);
    let unit = unit_kind.metres();
    if !(unit.is_finite() && unit > 0.0) {
        return Err(MotionError::Invalid(format!("unit must be > 0 metres, found {unit}")));
    }
    let (guessed_up, evidence, from_rest) = BvhUp::guess_explained(bvh);
    let up = match opts.up {
        BvhUp::Auto => guessed_up,
        u => u,
    };
    let up_rot = up.to_y_up();
    let tol_units = POSITION_CHANNEL_TOL_M / unit;
    let is_joint = |j: usize| !bvh.joints[j].end_site || bvh.joints[j].named;
    let mut ground_projection_roots = Vec::new();
    let keep: Vec<usize> = match opts.joints.as_ref() {
        None => {
            // skip ground-projection roots: while the root has a single JOINT child whose position channels are
            // animated, that child becomes the root (its world transform includes the dropped root's)
            let mut root = 0;
            loop {
                let ch: Vec<usize> =
                    (root + 1..bvh.joints.len()).filter(|&c| bvh.joints[c].parent == Some(root) && !bvh.joints[c].end_site).collect();
                if ch.len() == 1 && bvh.position_channel_deviation(ch[0]) > tol_units {
                    ground_projection_roots.push(bvh.joints[root].name.clone());
                    root = ch[0];
                } else {
                    break;
                }
            }
            let mut in_keep = vec![false; bvh.joints.len()];
            in_keep[root] = true;
            let mut keep = vec![root];
            for j in root + 1..bvh.joints.len() {
                if is_joint(j) && bvh.joints[j].parent.is_some_and(|p| in_keep[p]) {
                    in_keep[j] = true;
                    keep.push(j);
                }
            }
            keep
        }
        Some(names) => {
            let mut idx = Vec::new();
            for n in names {
                let j = bvh.joint_index(n).ok_or_else(|| {
                    MotionError::Invalid(format!(
                        "joint {n:?} not in the BVH (joints: {})",
                        bvh.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>().join(", ")
                    ))
                })?;
                if idx.contains(&j) {
                    return Err(MotionError::Invalid(format!("joint {n:?} selected twice")));
                }
                idx.push(j);
            }
            idx
        }
    };
    if keep.is_empty() {
        return Err(MotionError::Invalid("no joint selected".into()));
    }
    let mut new_index = vec![usize::MAX; bvh.joints.len()];
    for (i, &j) in keep.iter().enumerate() {
        new_index[j] = i;
    }
    let root = keep[0];
    // nearest kept ancestor and summed offset
    let mut parents = vec![-1i32; keep.len()];
    let mut offsets = vec![DVec3::ZERO; keep.len()];
    for (i, &j) in keep.iter().enumerate().skip(1) {
        let mut off = bvh.joints[j].offset;
        let mut a = bvh.joints[j].parent;
        while let Some(p) = a {
            if new_index[p] != usize::MAX {
                break;
            }
            off += bvh.joints[p].offset;
            a = bvh.joints[p].parent;
        }
        let Some(p) = a else {
            return Err(MotionError::Invalid(format!(
                "joint {:?} is not below the first selected joint {:?}",
                bvh.joints[j].name, bvh.joints[root].name
            )));
        };
        if new_index[p] >= i {
            return Err(MotionError::Invalid(format!(
                "joint {:?} is selected before its ancestor {:?}: list parents before children",
                bvh.joints[j].name, bvh.joints[p].name
            )));
        }
        parents[i] = new_index[p] as i32;
        offsets[i] = off;
    }
    for &j in &keep[1..] {
        let dev = bvh.position_channel_deviation(j);
        if dev > tol_units {
            return Err(MotionError::Invalid(format!(
                "joint {:?} has animated position channels ({:.4} m away from its OFFSET); the edge representation \
                 animates only the root: select joints starting at {:?} or below",
                bvh.joints[j].name,
                dev * unit,
                bvh.joints[j].name
            )));
        }
    }
    offsets[0] = bvh.joints[root].offset;
    let names: Vec<String> = keep.iter().map(|&j| bvh.joints[j].name.clone()).collect();
    let mut feet = Vec::new();
    for f in &opts.feet {
        let i = names.iter().position(|n| n == f).ok_or_else(|| {
            let listed: Vec<String> = names.iter().take(24).map(|n| shown(n)).collect();
            let more = if names.len() > listed.len() { format!(", ... ({} in all)", names.len()) } else { String::new() };
            MotionError::Invalid(format!("feet: foot joint {} is not among the selected joints ({}{more})", shown(f), listed.join(", ")))
        })?;
        feet.push(i);
    }
    let fps = opts.fps.unwrap_or(bvh.fps() as f32);
    let skeleton = Skeleton::new(names.clone(), parents.clone(), offsets.iter().map(|o| (*o * unit).as_vec3()).collect(), fps, feet)?;
    let n = keep.len();
    let mut rotations = Vec::with_capacity(bvh.frames * n);
    let mut root_positions = Vec::with_capacity(bvh.frames);
    let mut wfe = vec![DQuat::IDENTITY; n];
    for t in 0..bvh.frames {
        let (p, r) = bvh.world(t);
        for (i, &j) in keep.iter().enumerate() {
            if i == 0 {
                wfe[0] = up_rot * r[j];
                rotations.push(wfe[0].normalize().as_quat());
                continue;
            }
            let bp = bvh.joints[j].parent.expect("non-root kept joint has a parent");
            let w = up_rot * r[bp];
            let q = wfe[parents[i] as usize].inverse() * w;
            wfe[i] = w;
            rotations.push(q.normalize().as_quat());
        }
        root_positions.push((up_rot * (p[root] * unit)).as_vec3());
    }
    // sign convention of the trainer's dataset: w >= 0 in the first frame, then sign continuity over time
    for t in 0..bvh.frames {
        for i in 0..n {
            let q = rotations[t * n + i];
            let flip = if t == 0 { q.w < 0.0 } else { q.dot(rotations[(t - 1) * n + i]) < 0.0 };
            if flip {
                rotations[t * n + i] = -q;
            }
        }
    }
    let mut motion = Motion::new(rotations, root_positions, Vec::new(), skeleton.foot_joints.len())?;
    motion.contacts = official_contacts(&skeleton, &motion)?;
    // the report: what was left out, and how far the kept joints are from the file's own world positions
    let file_joints: Vec<usize> = (0..bvh.joints.len()).filter(|&j| is_joint(j)).collect();
    let dropped: Vec<usize> = file_joints.iter().copied().filter(|&j| new_index[j] == usize::MAX).collect();
    // a dropped joint keeps its position when it sits at a zero OFFSET from a kept (or such) joint
    let mut coincides = vec![false; bvh.joints.len()];
    for j in 0..bvh.joints.len() {
        coincides[j] = new_index[j] != usize::MAX
            || (bvh.joints[j].offset.length() * unit <= 1e-9
                && bvh.position_channel_deviation(j) * unit <= 1e-9
                && bvh.joints[j].parent.is_some_and(|p| coincides[p]));
    }
    let (mut max_change, mut worst) = (0.0f64, 0usize);
    let mut pos = vec![DVec3::ZERO; n];
    let mut wq = vec![DQuat::IDENTITY; n];
    for t in 0..motion.frames {
        let (p, _) = bvh.world(t);
        for i in 0..n {
            let q = motion.rotations[t * n + i].as_dquat();
            if i == 0 {
                wq[0] = q;
                pos[0] = motion.root_positions[t].as_dvec3();
            } else {
                let par = skeleton.parents[i] as usize;
                wq[i] = wq[par] * q;
                pos[i] = pos[par] + wq[i] * skeleton.offsets_m[i].as_dvec3();
            }
            let d = (pos[i] - up_rot * (p[keep[i]] * unit)).length();
            if d > max_change {
                (max_change, worst) = (d, i);
            }
        }
    }
    let name = |j: &usize| bvh.joints[*j].name.clone();
    let report = BvhReport {
        unit: unit_kind,
        metres_per_unit: unit,
        unit_guessed: opts.unit == BvhUnit::AutoHumanoid,
        rest_extent_m: BvhUnit::rest_extent(bvh) * unit,
        up,
        up_guessed: opts.up == BvhUp::Auto,
        extent_yz_m: (evidence.0 * unit, evidence.1 * unit),
        up_from_rest_pose: from_rest,
        file_joints: file_joints.iter().map(name).collect(),
        kept: names,
        dropped: dropped.iter().map(name).collect(),
        ground_projection_roots,
        lost: dropped.iter().filter(|&&j| !coincides[j]).map(name).collect(),
        reordered: keep.windows(2).any(|w| w[0] > w[1]),
        max_position_change_m: max_change,
        worst_joint: skeleton.joint_names[worst].clone(),
    };
    Ok(BvhConversion { skeleton, motion, report })
}

/// Contact labels by the official heuristic (spec §2.1), `(T, F)` 0/1: a foot is in contact at frame `t`
/// unless `|p(t+1) - p(t-1)| >= 0.05 · |offset(foot)|`; the first and last frames are in contact.
pub fn official_contacts(skeleton: &Skeleton, motion: &Motion) -> Result<Vec<f32>> {
    let pos = crate::fk::fk_positions(skeleton, motion)?;
    let (n, nf, tn) = (skeleton.len(), skeleton.foot_joints.len(), motion.frames);
    let mut c = vec![1.0f32; tn * nf];
    for (f, &j) in skeleton.foot_joints.iter().enumerate() {
        let thr = 0.05 * skeleton.offsets_m[j].length();
        for t in 1..tn.saturating_sub(1) {
            if (pos[(t + 1) * n + j] - pos[(t - 1) * n + j]).length() >= thr {
                c[t * nf + f] = 0.0;
            }
        }
    }
    Ok(c)
}

/// BVH layout of [`bvh_string`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BvhLayout {
    /// Official for the Jasper skeleton ([`Skeleton::is_jasper`]), generic otherwise.
    #[default]
    Auto,
    /// The official MoDi layout (any skeleton; meant for Jasper): dummies at every branching joint, leaves as End
    /// Sites named in a `#name:` comment.
    Official,
    /// Every joint a JOINT, dummies per `BvhWriteOptions::branch_mode`.
    Generic,
}

/// Options of the BVH writer.
#[derive(Clone, Debug)]
pub struct BvhWriteOptions {
    /// Layout (default Auto).
    pub layout: BvhLayout,
    /// Metres per file unit (default 0.01: centimetres, as the official files and most tools).
    pub unit_m: f64,
    /// Dummy policy of the generic layout (default Auto; the official layout always uses dummies).
    pub branch_mode: BranchMode,
    /// Rest pose of the written hierarchy (default: the standing T-pose of [`crate::pose`], OFFSETs pointing up the
    /// spine, out along the arms and down the legs, the motion re-expressed relative to it, exactly).
    pub rest: RestPose,
    /// Floor placement (default: the clip's lowest foot joint at y = 0, see [`crate::pose`]).
    pub ground: Ground,
}

impl Default for BvhWriteOptions {
    fn default() -> Self {
        BvhWriteOptions { layout: BvhLayout::Auto, unit_m: 0.01, branch_mode: BranchMode::Auto, rest: RestPose::default(), ground: Ground::default() }
    }
}

/// Write `motion` as BVH text (see the module doc for the layouts), in the world frame of `opts.rest` /
/// `opts.ground`. Euler channels are ZYX (`R = Rz · Ry · Rx`), degrees; positions in `unit_m`; Frame Time = 1 / fps.
pub fn bvh_string(skeleton: &Skeleton, motion: &Motion, opts: &BvhWriteOptions) -> Result<String> {
    skeleton.validate()?;
    motion.validate(skeleton)?;
    let (world_skeleton, world) = crate::pose::to_world(skeleton, &[motion], opts.rest, opts.ground)?;
    let (skeleton, motion) = (&world_skeleton, &world[0]);
    if !(opts.unit_m.is_finite() && opts.unit_m > 0.0) {
        return Err(MotionError::Invalid(format!("unit_m must be > 0, found {}", opts.unit_m)));
    }
    let official = match opts.layout {
        BvhLayout::Auto => skeleton.is_jasper(),
        BvhLayout::Official => true,
        BvhLayout::Generic => false,
    };
    let mode = if official { BranchMode::Always } else { opts.branch_mode };
    let rig = Rig::build(skeleton, &[motion], mode, &|s| s.to_string());
    let scale = 1.0 / opts.unit_m;
    let f = |v: Vec3| {
        let d = v.as_dvec3() * scale;
        format!("{:.6} {:.6} {:.6}", d.x, d.y, d.z)
    };
    // nodes written as JOINTs (with channels) vs as End Sites
    let end_site = |i: usize| official && rig.nodes[i].children.is_empty();
    let mut s = String::from("HIERARCHY\n");
    let mut order = Vec::new(); // nodes with channels, in file order
    fn emit(i: usize, depth: usize, rig: &Rig, s: &mut String, order: &mut Vec<usize>, end_site: &dyn Fn(usize) -> bool, f: &dyn Fn(Vec3) -> String) {
        let ind = "\t".repeat(depth);
        let n = &rig.nodes[i];
        if end_site(i) {
            let _ = writeln!(s, "{ind}End Site #name: {}\n{ind}{{\n{ind}\tOFFSET {}\n{ind}}}", n.name, f(n.translation));
            return;
        }
        let kw = if depth == 0 { "ROOT" } else { "JOINT" };
        let _ = writeln!(s, "{ind}{kw} {}\n{ind}{{\n{ind}\tOFFSET {}", n.name, f(n.translation));
        if depth == 0 {
            let _ = writeln!(s, "{ind}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation");
        } else {
            let _ = writeln!(s, "{ind}\tCHANNELS 3 Zrotation Yrotation Xrotation");
        }
        order.push(i);
        for &c in &n.children {
            emit(c, depth + 1, rig, s, order, end_site, f);
        }
        if n.children.is_empty() {
            // a JOINT leaf: short End Site along the incoming bone (or +Y)
            let dir = if n.translation.length() > 1e-6 { n.translation * 0.25 } else { Vec3::new(0.0, 0.02, 0.0) };
            let _ = writeln!(s, "{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET {}\n{ind}\t}}", f(dir));
        }
        let _ = writeln!(s, "{ind}}}");
    }
    emit(0, 0, &rig, &mut s, &mut order, &end_site, &f);
    let _ = writeln!(s, "MOTION\nFrames: {}\nFrame Time: {:.9}", motion.frames, 1.0 / skeleton.fps as f64);
    for t in 0..motion.frames {
        let mut row = Vec::with_capacity(order.len() * 3 + 3);
        let p = motion.root_positions[t].as_dvec3() * scale;
        row.extend([p.x, p.y, p.z]);
        for &i in &order {
            let q = rig.local_rotation(i, motion, t).as_dquat().normalize();
            let (z, y, x) = q.to_euler(EulerRot::ZYX);
            row.extend([z.to_degrees(), y.to_degrees(), x.to_degrees()]);
        }
        let line: Vec<String> = row.iter().map(|v| format!("{:.6}", if *v == 0.0 { 0.0 } else { *v })).collect();
        s.push_str(&line.join(" "));
        s.push('\n');
    }
    Ok(s)
}

/// Write a BVH file atomically (see [`bvh_string`]).
pub fn write_bvh(path: &Path, skeleton: &Skeleton, motion: &Motion, opts: &BvhWriteOptions) -> Result<()> {
    let s = bvh_string(skeleton, motion, opts)?;
    write_atomic(path, s.as_bytes())
}

/// Names of a skeleton's joints as they appear in a BVH written by [`bvh_string`]: use them as
/// `BvhImportOptions::joints` to read the file back onto the same skeleton (dummies are dropped).
pub fn joint_selection(skeleton: &Skeleton) -> Vec<String> {
    skeleton.joint_names.clone()
}
