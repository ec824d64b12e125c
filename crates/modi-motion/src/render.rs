//! PNG filmstrips / contact sheets of a motion: the skeleton (bones as thick lines, joints as dots) drawn from a
//! camera at a given azimuth / elevation, orthographic or perspective, on a ground grid; feet whose contact label
//! is `> 0.5` are marked with a filled disc. Panels show frames evenly spaced over the clip, left to right, top to
//! bottom; all panels share one scale, each is centred on its frame.

use crate::error::{MotionError, Result};
use crate::fk::fk_positions;
use crate::io::write_atomic;
use crate::motion::Motion;
use crate::skeleton::Skeleton;
use glam::{Vec2, Vec3};
use image::{Rgb, RgbImage};
use std::path::Path;

/// Projection of the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    Orthographic,
    /// Vertical field of view in degrees.
    Perspective {
        fov_y_deg: f32,
    },
}

/// Options of [`render_contact_sheet`].
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Camera azimuth around +Y in degrees; 0 = camera on +Z looking towards -Z.
    pub azimuth_deg: f32,
    /// Camera elevation in degrees (positive = looking down).
    pub elevation_deg: f32,
    pub projection: Projection,
    /// Number of panels (frames shown, evenly spaced, first and last included); clamped to the clip length.
    pub panels: usize,
    /// Panels per row (1 row = filmstrip).
    pub columns: usize,
    /// Panel size in pixels.
    pub panel_width: u32,
    pub panel_height: u32,
    /// Bone thickness in pixels.
    pub line_width_px: f32,
    pub background: [u8; 3],
    pub bone_colour: [u8; 3],
    pub contact_colour: [u8; 3],
    pub grid_colour: [u8; 3],
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            azimuth_deg: 30.0,
            elevation_deg: 15.0,
            projection: Projection::Perspective { fov_y_deg: 35.0 },
            panels: 8,
            columns: 8,
            panel_width: 200,
            panel_height: 260,
            line_width_px: 3.0,
            background: [250, 250, 245],
            bone_colour: [40, 70, 140],
            contact_colour: [220, 40, 40],
            grid_colour: [200, 200, 195],
        }
    }
}

/// Render `motion` into an RGB image of `columns × rows` panels.
pub fn render_contact_sheet(skeleton: &Skeleton, motion: &Motion, opts: &RenderOptions) -> Result<RgbImage> {
    if opts.panels == 0 || opts.columns == 0 || opts.panel_width < 8 || opts.panel_height < 8 {
        return Err(MotionError::Invalid("render: panels, columns must be >= 1 and panels >= 8 px".into()));
    }
    if !(opts.line_width_px.is_finite() && opts.line_width_px > 0.0 && opts.azimuth_deg.is_finite() && opts.elevation_deg.is_finite()) {
        return Err(MotionError::Invalid("render: line width, azimuth and elevation must be finite (width > 0)".into()));
    }
    if let Projection::Perspective { fov_y_deg } = opts.projection
        && !(fov_y_deg > 1.0 && fov_y_deg < 170.0)
    {
        return Err(MotionError::Invalid(format!("render: fov_y_deg must be in (1, 170), found {fov_y_deg}")));
    }
    let pos = fk_positions(skeleton, motion)?;
    let (n, tn) = (skeleton.len(), motion.frames);
    let panels = opts.panels.min(tn);
    let cols = opts.columns.min(panels);
    let rows = panels.div_ceil(cols);
    let frames: Vec<usize> = (0..panels).map(|k| if panels == 1 { 0 } else { (k * (tn - 1) + (panels - 1) / 2) / (panels - 1) }).collect();
    let ground = skeleton.foot_joints.iter().flat_map(|&j| (0..tn).map(move |t| t * n + j)).map(|i| pos[i].y).fold(f32::INFINITY, f32::min);
    let ground = if ground.is_finite() { ground } else { pos.iter().map(|p| p.y).fold(f32::INFINITY, f32::min) };
    // camera basis
    let (az, el) = (opts.azimuth_deg.to_radians(), opts.elevation_deg.to_radians());
    let back = Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
    let right = Vec3::Y.cross(back).try_normalize().unwrap_or(Vec3::X);
    let up = back.cross(right);
    // per-frame extent (relative to the frame's centre) for the shared scale
    let mut radius = 0.05f32;
    let mut centres = Vec::with_capacity(panels);
    for &t in &frames {
        let fp = &pos[t * n..(t + 1) * n];
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        for p in fp {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        lo.y = lo.y.min(ground);
        let c = (lo + hi) * 0.5;
        radius = radius.max(((hi - lo) * 0.5).length());
        centres.push(c);
    }
    let fit = 0.5 * opts.panel_width.min(opts.panel_height) as f32 * 0.9;
    let project = |p: Vec3, centre: Vec3| -> Option<Vec2> {
        let d = p - centre;
        let (x, y, z) = (d.dot(right), d.dot(up), d.dot(back));
        let s = match opts.projection {
            Projection::Orthographic => fit / radius,
            Projection::Perspective { fov_y_deg } => {
                let dist = radius / (fov_y_deg.to_radians() * 0.5).sin();
                let depth = dist - z;
                if depth < 1e-3 {
                    return None;
                }
                let focal = fit / (fov_y_deg.to_radians() * 0.5).tan();
                focal / depth
            }
        };
        Some(Vec2::new(x * s, -y * s))
    };
    let (pw, ph) = (opts.panel_width, opts.panel_height);
    let mut img = RgbImage::from_pixel(pw * cols as u32, ph * rows as u32, Rgb(opts.background));
    for (k, &t) in frames.iter().enumerate() {
        let (ox, oy) = ((k % cols) as u32 * pw, (k / cols) as u32 * ph);
        let centre = centres[k];
        let origin = Vec2::new(ox as f32 + pw as f32 * 0.5, oy as f32 + ph as f32 * 0.5);
        let clip = (ox as i64, oy as i64, (ox + pw) as i64, (oy + ph) as i64);
        let seg = |a: Vec3, b: Vec3, w: f32, col: [u8; 3], img: &mut RgbImage| {
            if let (Some(pa), Some(pb)) = (project(a, centre), project(b, centre)) {
                draw_segment(img, pa + origin, pb + origin, w, col, clip);
            }
        };
        // ground grid around the root, 0.5 m cells
        let root = pos[t * n];
        let (gx, gz) = ((root.x / 0.5).round() * 0.5, (root.z / 0.5).round() * 0.5);
        for i in -3..=3 {
            let o = i as f32 * 0.5;
            seg(Vec3::new(gx + o, ground, gz - 1.5), Vec3::new(gx + o, ground, gz + 1.5), 1.0, opts.grid_colour, &mut img);
            seg(Vec3::new(gx - 1.5, ground, gz + o), Vec3::new(gx + 1.5, ground, gz + o), 1.0, opts.grid_colour, &mut img);
        }
        let fp = &pos[t * n..(t + 1) * n];
        for c in 1..n {
            let p = skeleton.parents[c] as usize;
            seg(fp[p], fp[c], opts.line_width_px, opts.bone_colour, &mut img);
        }
        for &p in fp {
            seg(p, p, opts.line_width_px * 1.6, opts.bone_colour, &mut img);
        }
        for (f, &j) in skeleton.foot_joints.iter().enumerate() {
            if motion.contacts[t * skeleton.foot_joints.len() + f] > 0.5 {
                seg(fp[j], fp[j], opts.line_width_px * 3.5, opts.contact_colour, &mut img);
            }
        }
        // panel separators
        for x in ox..ox + pw {
            img.put_pixel(x, oy, Rgb(opts.grid_colour));
        }
        for y in oy..oy + ph {
            img.put_pixel(ox, y, Rgb(opts.grid_colour));
        }
    }
    Ok(img)
}

/// Draw an anti-aliased segment (a disc when `a == b`) of width `w`, clipped to `clip = (x0, y0, x1, y1)`.
fn draw_segment(img: &mut RgbImage, a: Vec2, b: Vec2, w: f32, col: [u8; 3], clip: (i64, i64, i64, i64)) {
    if !(a.is_finite() && b.is_finite()) {
        return;
    }
    let r = w * 0.5;
    let lo = a.min(b) - Vec2::splat(r + 1.0);
    let hi = a.max(b) + Vec2::splat(r + 1.0);
    let x0 = (lo.x.floor() as i64).max(clip.0);
    let y0 = (lo.y.floor() as i64).max(clip.1);
    let x1 = (hi.x.ceil() as i64).min(clip.2 - 1);
    let y1 = (hi.y.ceil() as i64).min(clip.3 - 1);
    let ab = b - a;
    let len2 = ab.length_squared();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
            let t = if len2 > 0.0 { ((p - a).dot(ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
            let d = (p - (a + ab * t)).length();
            let cover = (r + 0.5 - d).clamp(0.0, 1.0);
            if cover > 0.0 {
                let px = img.get_pixel_mut(x as u32, y as u32);
                for (dst, &src) in px.0.iter_mut().zip(&col) {
                    *dst = (*dst as f32 * (1.0 - cover) + src as f32 * cover).round() as u8;
                }
            }
        }
    }
}

/// Encode `img` as PNG and write it atomically.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| MotionError::Image { path: path.to_path_buf(), msg: e.to_string() })?;
    write_atomic(path, &bytes)
}

/// Render `motion` (see [`render_contact_sheet`]) and write it to `path` as PNG.
pub fn render_png(path: &Path, skeleton: &Skeleton, motion: &Motion, opts: &RenderOptions) -> Result<()> {
    let img = render_contact_sheet(skeleton, motion, opts)?;
    write_png(path, &img)
}
