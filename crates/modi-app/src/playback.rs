//! Timeline playback: play / pause / loop / speed over a clip of `frames` frames at `fps`, in seconds of motion time.

/// Playback state of the current clip.
#[derive(Clone, Debug, PartialEq)]
pub struct Playback {
    pub playing: bool,
    pub looping: bool,
    /// Playback speed factor (1 = real time), `(0, 4]`.
    pub speed: f32,
    /// Motion time in seconds, `[0, duration]`.
    pub time_s: f64,
    pub frames: usize,
    pub fps: f32,
}

impl Playback {
    pub fn new(frames: usize, fps: f32) -> Self {
        Playback { playing: true, looping: true, speed: 1.0, time_s: 0.0, frames: frames.max(1), fps: fps.max(1e-3) }
    }

    /// Adopts a new clip length, keeping the time where possible.
    pub fn set_clip(&mut self, frames: usize, fps: f32) {
        self.frames = frames.max(1);
        self.fps = fps.max(1e-3);
        self.time_s = self.time_s.min(self.last_time());
    }

    /// Time of the last frame, seconds.
    pub fn last_time(&self) -> f64 {
        (self.frames - 1) as f64 / self.fps as f64
    }

    /// Clip duration `frames / fps`, seconds (the loop period).
    pub fn duration(&self) -> f64 {
        self.frames as f64 / self.fps as f64
    }

    /// Advances by `dt` seconds of wall time while playing; wraps when looping, stops at the last frame otherwise.
    pub fn advance(&mut self, dt: f64) {
        if !(self.playing && dt.is_finite() && dt > 0.0) {
            return;
        }
        let t = self.time_s + dt * self.speed as f64;
        if self.looping {
            self.time_s = t.rem_euclid(self.duration());
        } else if t >= self.last_time() {
            self.time_s = self.last_time();
            self.playing = false;
        } else {
            self.time_s = t;
        }
    }

    /// Fractional frame position for smooth drawing, `[0, frames - 1]` (between the last frame and frame 0 while
    /// looping it holds the last frame).
    pub fn frame_f(&self) -> f32 {
        ((self.time_s * self.fps as f64) as f32).clamp(0.0, (self.frames - 1) as f32)
    }

    /// Frame shown (the one under the playhead).
    pub fn frame(&self) -> usize {
        self.frame_f().floor() as usize
    }

    /// Jumps to frame `k` (clamped).
    pub fn set_frame(&mut self, k: usize) {
        self.time_s = k.min(self.frames - 1) as f64 / self.fps as f64;
    }

    /// Play/pause; restarts from 0 when at the end of a non-looping clip.
    pub fn toggle(&mut self) {
        if !self.playing && !self.looping && self.frame() + 1 >= self.frames {
            self.time_s = 0.0;
        }
        self.playing = !self.playing;
    }

    /// "frame 12 / 64 · 0.40 s / 2.13 s @ 30 fps".
    pub fn counter(&self) -> String {
        format!("frame {} / {} · {:.2} s / {:.2} s @ {} fps", self.frame() + 1, self.frames, self.time_s, self.duration(), self.fps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loops_and_stops() {
        let mut p = Playback::new(64, 30.0);
        p.advance(1.0);
        assert_eq!(p.frame(), 30);
        p.speed = 2.0;
        p.advance(1.0); // 3 s > 64/30 = 2.1333 s: wraps to 3 - 2.1333 = 0.8667 s = frame 26
        assert_eq!(p.frame(), 26);
        p.looping = false;
        p.speed = 1.0;
        p.advance(5.0);
        assert!(!p.playing);
        assert_eq!(p.frame(), 63);
        p.toggle();
        assert!(p.playing);
        assert_eq!(p.frame(), 0);
        p.set_frame(100);
        assert_eq!(p.frame(), 63);
        assert!(p.counter().starts_with("frame 64 / 64"));
        p.playing = false;
        p.advance(1.0);
        assert_eq!(p.frame(), 63, "paused: time does not move");
    }
}
