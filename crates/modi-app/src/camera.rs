//! Orbit / pan / zoom camera around a focus point (the root when following it), y up, metres.

use glam::{Mat4, Vec3};

/// An orbit camera.
#[derive(Clone, Debug, PartialEq)]
pub struct OrbitCamera {
    /// Rotation around +y, radians (0 looks along −z, from +z).
    pub yaw: f32,
    /// Elevation, radians, `[-1.4, 1.4]`.
    pub pitch: f32,
    /// Distance from the focus, metres, `[0.5, 50]`.
    pub distance: f32,
    /// Offset added to the focus by panning, metres.
    pub pan: Vec3,
    /// Follow the character's root (else look at `fixed_focus`).
    pub follow: bool,
    /// Focus when not following, metres.
    pub fixed_focus: Vec3,
    /// Vertical field of view, radians.
    pub fov_y: f32,
}

impl Default for OrbitCamera {
    fn default() -> Self {
        OrbitCamera {
            yaw: 0.6,
            pitch: 0.25,
            distance: 4.0,
            pan: Vec3::ZERO,
            follow: true,
            fixed_focus: Vec3::new(0.0, 0.9, 0.0),
            fov_y: 40f32.to_radians(),
        }
    }
}

impl OrbitCamera {
    /// Orbits by a pointer drag of `(dx, dy)` points.
    pub fn orbit(&mut self, dx: f32, dy: f32) {
        self.yaw -= dx * 0.01;
        self.pitch = (self.pitch + dy * 0.01).clamp(-1.4, 1.4);
    }

    /// Zooms by a scroll of `dy` points (positive = closer).
    pub fn zoom(&mut self, dy: f32) {
        self.distance = (self.distance * (-dy * 0.002).exp()).clamp(0.5, 50.0);
    }

    /// Pans by a drag of `(dx, dy)` points in a viewport `height` points tall (the focus follows the pointer).
    pub fn pan_by(&mut self, dx: f32, dy: f32, height: f32) {
        let (right, up, _) = self.basis();
        let metres_per_point = 2.0 * self.distance * (self.fov_y * 0.5).tan() / height.max(1.0);
        self.pan += (-right * dx + up * dy) * metres_per_point;
    }

    /// `(right, up, back)`: camera axes in world space (back points from the focus to the eye).
    pub fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let back = Vec3::new(self.pitch.cos() * self.yaw.sin(), self.pitch.sin(), self.pitch.cos() * self.yaw.cos());
        let right = Vec3::Y.cross(back).normalize_or(Vec3::X);
        let up = back.cross(right);
        (right, up, back)
    }

    /// The focus point for a character whose root is at `root` (metres) standing on `ground_y`.
    pub fn focus(&self, root: Vec3, ground_y: f32) -> Vec3 {
        let base = if self.follow { Vec3::new(root.x, ground_y + 0.9, root.z) } else { self.fixed_focus };
        base + self.pan
    }

    pub fn eye(&self, focus: Vec3) -> Vec3 {
        focus + self.basis().2 * self.distance
    }

    /// World → clip matrix (wgpu depth range 0..1) for an `aspect` = width / height viewport.
    pub fn view_proj(&self, focus: Vec3, aspect: f32) -> Mat4 {
        let view = glam::camera::rh::view::look_at_mat4(self.eye(focus), focus, Vec3::Y);
        let proj = glam::camera::rh::proj::directx::perspective(self.fov_y, aspect.max(1e-3), 0.05, 200.0);
        proj * view
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn focus_projects_to_centre_and_zoom_clamps() {
        let mut c = OrbitCamera::default();
        let f = c.focus(Vec3::new(3.0, 1.0, -2.0), 0.0);
        assert_eq!(f, Vec3::new(3.0, 0.9, -2.0));
        let clip = c.view_proj(f, 1.5) * f.extend(1.0);
        assert!((clip.x / clip.w).abs() < 1e-5 && (clip.y / clip.w).abs() < 1e-5);
        assert!((c.eye(f) - f).length() - 4.0 < 1e-5);
        c.zoom(1e6);
        assert_eq!(c.distance, 0.5);
        c.follow = false;
        c.pan_by(10.0, 0.0, 100.0);
        assert!(c.focus(Vec3::ZERO, 0.0).distance(c.fixed_focus) > 0.0);
        // a point right of the focus projects right of the centre
        let (right, _, _) = c.basis();
        let f = c.focus(Vec3::ZERO, 0.0);
        let p = c.view_proj(f, 1.0) * (f + right * 0.1).extend(1.0);
        assert!(p.x / p.w > 0.0);
    }
}
