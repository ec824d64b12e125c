//! PNG rendering, motion statistics (hand-computed oracles) and atomic writes.
mod common;

use common::*;
use glam::{Quat, Vec3};
use modi_motion::render::{Projection, RenderOptions, render_contact_sheet, render_png};
use modi_motion::stats::{StatsOptions, motion_stats};
use modi_motion::{Motion, Skeleton};

#[test]
fn rendered_png_shows_the_character() {
    let s = Skeleton::jasper();
    let mut m = random_motion(&s, 48, 3);
    for c in m.contacts.iter_mut() {
        *c = 1.0;
    }
    let opts = RenderOptions { panels: 6, columns: 3, ..Default::default() };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sheet.png");
    render_png(&path, &s, &m, &opts).unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (3 * opts.panel_width, 2 * opts.panel_height));
    let panel = |k: u32| -> Vec<[u8; 3]> {
        let (ox, oy) = ((k % 3) * opts.panel_width, (k / 3) * opts.panel_height);
        let mut v = Vec::new();
        for y in oy + 1..oy + opts.panel_height {
            for x in ox + 1..ox + opts.panel_width {
                v.push(img.get_pixel(x, y).0);
            }
        }
        v
    };
    for k in 0..6 {
        let p = panel(k);
        let bone = p.iter().filter(|c| **c == opts.bone_colour).count();
        let contact = p.iter().filter(|c| **c == opts.contact_colour).count();
        assert!(bone > 100, "panel {k}: only {bone} bone pixels");
        assert!(contact > 10, "panel {k}: feet in contact not marked ({contact} px)");
    }
    let differing = panel(0).iter().zip(panel(5).iter()).filter(|(a, b)| a != b).count();
    assert!(differing > 200, "first and last frames look the same ({differing} px differ)");
}

#[test]
fn orthographic_front_view_projects_a_vertical_bone_to_the_centre_column() {
    let s = Skeleton::new(vec!["r".into(), "top".into()], vec![-1, 0], vec![Vec3::ZERO, Vec3::Y], 30.0, vec![]).unwrap();
    let m = Motion::new(vec![Quat::IDENTITY; 2], vec![Vec3::ZERO], vec![], 0).unwrap();
    let opts = RenderOptions {
        azimuth_deg: 0.0,
        elevation_deg: 0.0,
        projection: Projection::Orthographic,
        panels: 1,
        columns: 1,
        panel_width: 101,
        panel_height: 101,
        ..Default::default()
    };
    let img = render_contact_sheet(&s, &m, &opts).unwrap();
    // the bone spans y in [0, 1] around its centre 0.5: drawn along column 50, from row ~5 to ~95
    for y in [20, 50, 80] {
        assert_eq!(img.get_pixel(50, y).0, opts.bone_colour, "row {y}");
        assert_eq!(img.get_pixel(20, y).0, opts.background, "row {y}");
    }
    // bad options are errors, not panics
    assert!(render_contact_sheet(&s, &m, &RenderOptions { panels: 0, ..Default::default() }).is_err());
    assert!(render_contact_sheet(&s, &m, &RenderOptions { projection: Projection::Perspective { fov_y_deg: 0.0 }, ..Default::default() }).is_err());
}

/// root -> foot (1 m straight down); the root follows `root(t)`.
fn foot_motion(root: impl Fn(usize) -> Vec3, frames: usize, label: impl Fn(usize) -> f32) -> (Skeleton, Motion) {
    let s = Skeleton::new(vec!["root".into(), "foot".into()], vec![-1, 0], vec![Vec3::ZERO, -Vec3::Y], 30.0, vec![1]).unwrap();
    let m = Motion::new(vec![Quat::IDENTITY; 2 * frames], (0..frames).map(root).collect(), (0..frames).map(label).collect(), 1).unwrap();
    (s, m)
}

#[test]
fn foot_skating_by_hand() {
    let o = StatsOptions::default(); // 5 cm, 0.5 m/s
    // 0.1 m per frame at 30 fps = 3 m/s, foot on the ground: every foot-frame t >= 1 skates
    let (s, m) = foot_motion(|t| Vec3::new(0.1 * t as f32, 1.0, 0.0), 10, |_| 1.0);
    let st = motion_stats(&s, &m, &o).unwrap();
    assert_eq!((st.foot_low_frames, st.foot_skating_frames), (9, 9));
    assert_eq!(st.foot_skating_ratio, 1.0);
    // 1 cm per frame = 0.3 m/s: no skating
    let (s, m) = foot_motion(|t| Vec3::new(0.01 * t as f32, 1.0, 0.0), 10, |_| 1.0);
    assert_eq!(motion_stats(&s, &m, &o).unwrap().foot_skating_ratio, 0.0);
    // fast, but the foot is 20 cm up on odd frames: only even frames (2, 4, 6, 8) are low, and they skate
    let (s, m) = foot_motion(|t| Vec3::new(0.1 * t as f32, if t % 2 == 1 { 1.2 } else { 1.0 }, 0.0), 10, |_| 1.0);
    let st = motion_stats(&s, &m, &o).unwrap();
    assert_eq!((st.foot_low_frames, st.foot_skating_frames), (4, 4));
    // vertical motion only is not skating (horizontal speed)
    let (s, m) = foot_motion(|t| Vec3::new(0.0, 1.0 + 0.001 * t as f32, 0.0), 10, |_| 1.0);
    assert_eq!(motion_stats(&s, &m, &o).unwrap().foot_skating_frames, 0);
}

#[test]
fn contact_agreement_jerk_drift_quaternions_by_hand() {
    // static foot: kinematic contact everywhere; labels 1 on the first half only -> agreement 0.5
    let (s, m) = foot_motion(|_| Vec3::new(0.0, 1.0, 0.0), 10, |t| if t < 5 { 1.0 } else { 0.0 });
    let st = motion_stats(&s, &m, &StatsOptions::default()).unwrap();
    assert_eq!(st.contact_agreement, Some(0.5));
    // x(t) = c t^3 (t in frames): third difference 6c per frame^3 -> jerk 6 c fps^3 for both joints
    let c = 1e-4f32;
    let (s, m) = foot_motion(|t| Vec3::new(c * (t as f32).powi(3), 1.0, 0.0), 12, |_| 1.0);
    let st = motion_stats(&s, &m, &StatsOptions::default()).unwrap();
    let want = 6.0 * c * 30f32.powi(3);
    let got = st.mean_jerk_mps3.unwrap();
    assert!((got - want).abs() < 1e-3 * want, "jerk {got} vs {want}");
    // bone lengths are preserved by rotation FK
    let js = Skeleton::jasper();
    let rm = random_motion(&js, 30, 8);
    let st = motion_stats(&js, &rm, &StatsOptions::default()).unwrap();
    assert!(st.bone_length_drift_m < 1e-6, "{}", st.bone_length_drift_m);
    assert_eq!(st.non_unit_quats, 0);
    // quaternion health: 3 raw quaternions of norm 2, one entity flipping sign every frame
    let frames = 6;
    let mut rot = vec![Quat::IDENTITY; 2 * frames];
    rot[0] *= 2.0;
    rot[2] *= 2.0;
    rot[4] *= 2.0;
    for t in 0..frames {
        if t % 2 == 1 {
            rot[t * 2 + 1] = -Quat::IDENTITY;
        }
    }
    let m = Motion::new(rot, vec![Vec3::Y; frames], vec![1.0; frames], 1).unwrap();
    let st = motion_stats(&s, &m, &StatsOptions::default()).unwrap();
    assert_eq!(st.non_unit_quats, 3);
    assert!((st.max_quat_norm_error - 1.0).abs() < 1e-6);
    assert_eq!(st.quat_sign_flips, frames - 1);
}

#[test]
fn atomic_write_replaces_and_leaves_no_temp_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("out.bin");
    modi_motion::io::write_atomic(&p, b"first").unwrap();
    modi_motion::io::write_atomic(&p, b"second").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"second");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    let bad = dir.path().join("missing/out.bin");
    let e = modi_motion::io::write_atomic(&bad, b"x").unwrap_err();
    assert!(e.to_string().contains("missing/out.bin"), "{e}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}
