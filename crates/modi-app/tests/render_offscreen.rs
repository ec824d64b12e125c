//! The viewport's wgpu pipelines without a window (lavapipe or any adapter): a standing Jasper skeleton drawn
//! through `render::render_offscreen` shows body-coloured pixels where its joints project, red on the contact foot,
//! the background colour exactly in the empty corner, and a grid line below the character.

use glam::Vec3;
use modi_app::camera::OrbitCamera;
use modi_app::render::render_offscreen;
use modi_app::scene::{self, Scene, Style, Uniforms};
use modi_motion::Skeleton;

use eframe::wgpu;

fn device() -> Option<(wgpu::Device, wgpu::Queue, String)> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default())).ok()?;
    let name = format!("{} ({:?})", adapter.get_info().name, adapter.get_info().backend);
    let (d, q) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default())).ok()?;
    Some((d, q, name))
}

#[test]
fn offscreen_scene_shows_character_contacts_and_grid() {
    let Some((device, queue, name)) = device() else {
        assert!(std::env::var_os("CI").is_none(), "CI is set but no wgpu adapter exists (install mesa-vulkan-drivers)");
        eprintln!("\n*** SKIPPING offscreen render test: no wgpu adapter (apt-get install mesa-vulkan-drivers) ***\n");
        return;
    };
    let sk = Skeleton::jasper();
    // stand the rest pose on the ground: feet at y = 0
    let mut pose = sk.rest_positions();
    let lowest = pose.iter().map(|p| p.y).fold(f32::INFINITY, f32::min);
    pose.iter_mut().for_each(|p| p.y -= lowest);
    let style = Style::default();
    let cam = OrbitCamera::default();
    let focus = cam.focus(pose[0], 0.0);
    let (w, h) = (320u32, 240u32);
    let vp = cam.view_proj(focus, w as f32 / h as f32);
    let scene = Scene {
        uniforms: Uniforms::new(vp, cam.eye(focus)),
        capsules: scene::character(&sk, &pose, &[true, false], &scene::bone_radii(&sk), &style),
        lines: scene::ground_grid(focus, 0.0, 6, &style),
        background: style.background,
    };
    for samples in [4, 1] {
        let px = render_offscreen(&device, &queue, &scene, [w, h], samples).unwrap();
        assert_eq!(px.len(), (w * h * 4) as usize);
        let at = |x: u32, y: u32| -> [u8; 4] {
            let i = ((y * w + x) * 4) as usize;
            [px[i], px[i + 1], px[i + 2], px[i + 3]]
        };
        let to_px = |p: Vec3| {
            let s = scene::project(vp, [0.0, 0.0], [w as f32, h as f32], p).unwrap();
            (s[0] as u32, s[1] as u32)
        };
        // 1. the top-left corner is sky: exactly the clear colour (0.13, 0.14, 0.17) -> (33, 36, 43) in Rgba8Unorm
        let bg = style.background.map(|c| (c * 255.0).round() as u8);
        assert_eq!(&at(2, 2)[..3], &bg[..3], "clear colour");
        // 2. orange body pixels around the projected spine (joint 2) and the left upper leg (mid of 14-15)
        let orange = |p: [u8; 4]| p[0] > 110 && p[0] as i32 - p[2] as i32 > 60 && p[1] > 50;
        for j in [(2usize, 3usize), (14, 15)] {
            let (x, y) = to_px((pose[j.0] + pose[j.1]) * 0.5);
            let hits = (-2i32..=2)
                .flat_map(|dx| (-2i32..=2).map(move |dy| (dx, dy)))
                .filter(|(dx, dy)| orange(at((x as i32 + dx) as u32, (y as i32 + dy) as u32)))
                .count();
            assert!(hits >= 10, "bone {j:?} at ({x}, {y}): {hits} / 25 body pixels");
        }
        // 3. the left foot (contact) is red, the right foot (no contact) is orange
        let red = |p: [u8; 4]| p[0] > 110 && p[1] < 80 && p[2] < 80;
        let (lx, ly) = to_px(pose[16]);
        let (rx, ry) = to_px(pose[19]);
        assert!(red(at(lx, ly)), "left foot {:?}", at(lx, ly));
        assert!(orange(at(rx, ry)) && !red(at(rx, ry)), "right foot {:?}", at(rx, ry));
        // 4. some grid pixels (grey, lighter than the background) in the bottom rows
        let grey = (0..w)
            .filter(|&x| {
                let p = at(x, h - 3);
                p[0] > bg[0] + 10 && (p[0] as i32 - p[2] as i32).abs() < 20
            })
            .count();
        assert!(grey > 0, "no grid line in the bottom rows");
        eprintln!("offscreen render on {name}, {samples} sample(s): ok");
    }
}
