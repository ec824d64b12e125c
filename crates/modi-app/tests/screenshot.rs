//! Screenshot test under Xvfb with lavapipe: `modi-app --screenshot` renders the first frames of a motion and
//! writes the whole window; the viewport must contain the character (its orange / red pixels around the projected
//! skeleton) and two screenshots at different motion times must differ. In CI (`CI` set) the test fails when it
//! cannot run; locally it skips loudly without Xvfb.

use std::path::Path;
use std::process::Command;

fn have(cmd: &str) -> bool {
    Command::new("sh").arg("-c").arg(format!("command -v {cmd}")).output().is_ok_and(|o| o.status.success())
}

struct Shot {
    img: image::RgbaImage,
    viewport: [f32; 4],
    bbox: [f32; 4],
    report: serde_json::Value,
}

fn shoot(dir: &Path, name: &str, time_s: f64) -> Shot {
    let png = dir.join(format!("{name}.png"));
    let json = dir.join(format!("{name}.json"));
    let xdg = dir.join("xdg");
    std::fs::create_dir_all(&xdg).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&xdg, std::fs::Permissions::from_mode(0o700)).unwrap();
    }
    let mut cmd = Command::new("xvfb-run");
    cmd.args(["-a", "-s", "-screen 0 1400x900x24", env!("CARGO_BIN_EXE_modi-app")]);
    if !modi::HAS_DEFAULT_MODEL {
        cmd.arg("--random-model=1");
    }
    cmd.args(["--seed", "3", "--screenshot"]).arg(&png).arg("--screenshot-time").arg(time_s.to_string()).arg("--report").arg(&json);
    cmd.env("XDG_RUNTIME_DIR", &xdg);
    let out = cmd.output().expect("running xvfb-run modi-app");
    let log = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "modi-app --screenshot failed:\n{log}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let arr = |k: &str| -> [f32; 4] {
        let v = report[k].as_array().unwrap_or_else(|| panic!("report lacks {k}: {report}"));
        [0, 1, 2, 3].map(|i| v[i].as_f64().unwrap() as f32)
    };
    let img = image::open(&png).unwrap().to_rgba8();
    eprintln!("{name}: {}x{}, renderer {}, generator {}", img.width(), img.height(), report["renderer"], report["generator"]);
    Shot { img, viewport: arr("viewport_px"), bbox: arr("character_bbox_px"), report }
}

/// Character pixels: the orange body / red contact colours after lighting (background, grid and trajectory are
/// grey or blue).
fn is_character(p: &image::Rgba<u8>) -> bool {
    let [r, g, b, _] = p.0;
    r > 110 && r as i32 - b as i32 > 60 && r >= g
}

fn in_rect(x: u32, y: u32, r: [f32; 4], margin: f32) -> bool {
    let (x, y) = (x as f32 + 0.5, y as f32 + 0.5);
    x >= r[0] - margin && x < r[2] + margin && y >= r[1] - margin && y < r[3] + margin
}

#[test]
fn screenshot_shows_the_moving_character() {
    let ci = std::env::var_os("CI").is_some();
    if !have("xvfb-run") || !have("Xvfb") {
        assert!(!ci, "CI is set but xvfb-run / Xvfb is not installed: the screenshot test cannot run");
        eprintln!("\n*** SKIPPING screenshot test: xvfb-run / Xvfb not found (apt-get install xvfb). In CI this fails. ***\n");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let a = shoot(dir.path(), "a", 0.2);
    let b = shoot(dir.path(), "b", 1.2);
    assert!(a.report["renderer"].as_str().unwrap().starts_with("wgpu"), "drawn through the wgpu paint callback");
    assert_eq!(a.img.dimensions(), b.img.dimensions());
    let vp = a.viewport;
    assert!(vp[2] - vp[0] > 200.0 && vp[3] - vp[1] > 200.0, "viewport {vp:?}");
    for s in [&a, &b] {
        let (mut inside_vp, mut near_skeleton) = (0usize, 0usize);
        for (x, y, p) in s.img.enumerate_pixels() {
            if in_rect(x, y, vp, 0.0) && is_character(p) {
                inside_vp += 1;
                if in_rect(x, y, s.bbox, 40.0) {
                    near_skeleton += 1;
                }
            }
        }
        eprintln!("character pixels in the viewport: {inside_vp}, near the projected skeleton {:?}: {near_skeleton}", s.bbox);
        assert!(inside_vp > 300, "too few character pixels in the viewport: {inside_vp}");
        assert!(near_skeleton as f32 >= 0.95 * inside_vp as f32, "character pixels away from the skeleton: {near_skeleton} / {inside_vp}");
    }
    let mut differ = 0usize;
    for (x, y, p) in a.img.enumerate_pixels() {
        if in_rect(x, y, vp, 0.0) {
            let q = b.img.get_pixel(x, y);
            if p.0.iter().zip(q.0.iter()).any(|(u, v)| (*u as i32 - *v as i32).abs() > 30) {
                differ += 1;
            }
        }
    }
    eprintln!("viewport pixels differing between t = 0.2 s and 1.2 s: {differ}");
    assert!(differ > 500, "the two screenshots barely differ ({differ} pixels): the character does not move");
}
