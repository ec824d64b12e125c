//! Hand-checked FK and decoding tests (oracle: values computed by hand in the comments).
mod common;

use common::*;
use glam::{Quat, Vec3};
use modi_motion::{Motion, MotionCodec, MotionError, Skeleton, fk_positions};
use std::f32::consts::FRAC_PI_2;

fn chain() -> Skeleton {
    Skeleton::new(
        vec!["root".into(), "j1".into(), "j2".into()],
        vec![-1, 0, 1],
        vec![Vec3::ZERO, Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 1.0, 0.0)],
        30.0,
        vec![2],
    )
    .unwrap()
}

fn close(a: Vec3, b: Vec3, tol: f32) {
    assert!((a - b).length() <= tol, "{a:?} vs {b:?} (tol {tol})");
}

#[test]
fn two_bone_chain_known_answers() {
    let s = chain();
    // q0 = Rz(90), q1 = identity (under-root edge), q2 = Rz(90) (local rotation of j1), root at (1, 2, 3):
    // R1 = Rz90, p1 = (1,2,3) + Rz90 (0,1,0) = (0,2,3); R2 = Rz180, p2 = (0,2,3) + (0,-1,0) = (0,1,3).
    let rz = Quat::from_rotation_z(FRAC_PI_2);
    let m = Motion::new(vec![rz, Quat::IDENTITY, rz], vec![Vec3::new(1.0, 2.0, 3.0)], vec![], 1).unwrap();
    let p = fk_positions(&s, &m).unwrap();
    close(p[0], Vec3::new(1.0, 2.0, 3.0), 1e-6);
    close(p[1], Vec3::new(0.0, 2.0, 3.0), 1e-6);
    close(p[2], Vec3::new(0.0, 1.0, 3.0), 1e-6);
    // the single-frame entry point gives the same, and the world-from-edge rotations R1 = Rz90, R2 = Rz180
    let (mut fp, mut fw) = ([Vec3::ZERO; 3], [Quat::IDENTITY; 3]);
    modi_motion::fk_frame(&s, &m.rotations, m.root_positions[0], &mut fp, &mut fw).unwrap();
    close(fp[2], Vec3::new(0.0, 1.0, 3.0), 1e-6);
    assert!(fw[2].angle_between(Quat::from_rotation_z(std::f32::consts::PI)) < 1e-6);
    assert!(modi_motion::fk_frame(&s, &m.rotations[..2], Vec3::ZERO, &mut fp, &mut fw).is_err());

    // second case: offsets (0,1,0), (1,0,0); q0 = I, q1 = Rx90, q2 = Ry90, root at 0:
    // p1 = Rx90 (0,1,0) = (0,0,1); R2 = Rx90 Ry90; Ry90 (1,0,0) = (0,0,-1); Rx90 (0,0,-1) = (0,1,0); p2 = (0,1,1).
    let mut s2 = s.clone();
    s2.offsets_m[2] = Vec3::X;
    let m2 =
        Motion::new(vec![Quat::IDENTITY, Quat::from_rotation_x(FRAC_PI_2), Quat::from_rotation_y(FRAC_PI_2)], vec![Vec3::ZERO], vec![], 1).unwrap();
    let p = fk_positions(&s2, &m2).unwrap();
    close(p[1], Vec3::new(0.0, 0.0, 1.0), 1e-6);
    close(p[2], Vec3::new(0.0, 1.0, 1.0), 1e-6);
}

#[test]
fn identity_rotations_give_rest_pose() {
    let s = Skeleton::jasper();
    let root = Vec3::new(0.3, -0.2, 1.5);
    let m = Motion::new(vec![Quat::IDENTITY; 20 * 2], vec![root; 2], vec![], 2).unwrap();
    let p = fk_positions(&s, &m).unwrap();
    let rest = s.rest_positions();
    for t in 0..2 {
        for j in 0..20 {
            close(p[t * 20 + j], rest[j] - rest[0] + root, 1e-6);
        }
    }
    // LeftFoot by hand: sum of LeftUpLeg, LeftLeg, LeftFoot offsets (cm) / 100
    let lf = Vec3::new(6.8577 - 0.36759 + 0.36759, -6.739601 - 34.731552 - 34.656704, 0.3121 - 4.5724 - 6.0674) * 0.01;
    close(p[16] - root, lf, 1e-6);
}

/// Tensor index of the channel-major (B, 4, J, T) layout.
fn at(b: usize, k: usize, j: usize, t: usize, jn: usize, tn: usize) -> usize {
    ((b * 4 + k) * jn + j) * tn + t
}

#[test]
fn decode_by_hand() {
    let s = chain(); // 3 joints + global + 1 contact = 5 entities
    let (jn, tn, bn) = (5, 3, 2);
    let mut mean = vec![[0.0f32; 4]; jn];
    let mut std = vec![[1.0f32; 4]; jn];
    // entity 1's quaternion: mean w = 1, std 1e-9 (constant identity edge, like the official under-root edges)
    mean[1] = [1.0, 0.0, 0.0, 0.0];
    std[1] = [1e-9; 4];
    // velocity entity: std 2 on x
    std[3] = [2.0, 1.0, 1.0, 1.0];
    let codec = MotionCodec::new(&s, mean, std, 0.01).unwrap();
    let mut x = vec![0.0f32; bn * 4 * jn * tn];
    for b in 0..bn {
        for t in 0..tn {
            // entity 0: (w,x,y,z) = (0, 0, 0, 3) -> Rz(180) after normalisation; entity 2: (2, 0, 0, 0) -> identity
            x[at(b, 3, 0, t, jn, tn)] = 3.0;
            x[at(b, 0, 2, t, jn, tn)] = 2.0;
            // entity 1 (normalised 5.0 * 1e-9 + mean) ~ identity
            x[at(b, 2, 1, t, jn, tn)] = 5.0;
            // velocity (x normalised 0.5 * std 2 = 1 cm per frame; y = t cm in motion 1)
            x[at(b, 0, 3, t, jn, tn)] = 0.5;
            x[at(b, 1, 3, t, jn, tn)] = if b == 1 { t as f32 } else { 0.0 };
            // contact label
            x[at(b, 0, 4, t, jn, tn)] = t as f32 * 0.5;
        }
    }
    let ms = codec.decode(&x, bn, tn).unwrap();
    assert_eq!(ms.len(), 2);
    let m = &ms[1];
    // raw norms: entity 0 has |q| = 3, entity 2 has 2
    assert!((m.quat_norms[0] - 3.0).abs() < 1e-6 && (m.quat_norms[2] - 2.0).abs() < 1e-6);
    let r0 = m.rotation(0, 0);
    assert!((r0.z - 1.0).abs() < 1e-6 && r0.w.abs() < 1e-6, "{r0:?}");
    assert!(m.rotation(2, 1).angle_between(Quat::IDENTITY) < 1e-6);
    assert!(m.rotation(1, 2).angle_between(Quat::IDENTITY) < 1e-6);
    // root: cumulative sum, p[0] = v[0]: x = 1, 2, 3 cm; y (motion 1) = 0, 1, 3 cm
    for (t, want) in [(0, Vec3::new(0.01, 0.0, 0.0)), (1, Vec3::new(0.02, 0.01, 0.0)), (2, Vec3::new(0.03, 0.03, 0.0))] {
        close(m.root_positions[t], want, 1e-7);
    }
    close(ms[0].root_positions[2], Vec3::new(0.03, 0.0, 0.0), 1e-7);
    assert_eq!(m.contacts, vec![0.0, 0.5, 1.0]);
    assert_eq!(m.contact_labels(), vec![false, false, true]);
    // sigmoid(12 (x - 0.5)): 1 / (1 + e^6) at 0, 0.5 at 0.5
    let pr = m.contact_probabilities();
    assert!((pr[0] - 1.0 / (1.0 + 6f32.exp())).abs() < 1e-7 && (pr[1] - 0.5).abs() < 1e-7);
}

#[test]
fn decode_rejects_bad_input() {
    let s = chain();
    let codec = MotionCodec::identity(&s, 0.01);
    let (jn, tn) = (5, 4);
    let mut x = vec![0.0f32; 4 * jn * tn];
    for j in 0..3 {
        for t in 0..tn {
            x[at(0, 0, j, t, jn, tn)] = 1.0;
        }
    }
    assert!(codec.decode(&x, 1, tn).is_ok());
    // wrong size
    match codec.decode(&x[1..], 1, tn) {
        Err(MotionError::Shape { .. }) => {}
        other => panic!("expected a shape error, got {other:?}"),
    }
    // NaN names the element
    let mut y = x.clone();
    y[at(0, 2, 1, 3, jn, tn)] = f32::NAN;
    let e = codec.decode(&y, 1, tn).unwrap_err();
    assert!(matches!(e, MotionError::NonFinite { .. }), "{e}");
    assert!(e.to_string().contains("[b=0][k=2][j=1][t=3]"), "{e}");
    // zero quaternion
    let mut z = x.clone();
    z[at(0, 0, 2, 1, jn, tn)] = 0.0;
    let e = codec.decode(&z, 1, tn).unwrap_err();
    assert!(e.to_string().contains("entity 2 at frame 1"), "{e}");
    // NaN in a hand-built motion
    assert!(Motion::new(vec![Quat::IDENTITY; 3], vec![Vec3::new(f32::NAN, 0.0, 0.0)], vec![], 1).is_err());
    // wrong mean table size
    assert!(MotionCodec::new(&s, vec![[0.0; 4]; 4], vec![[1.0; 4]; 5], 0.01).is_err());
}

#[test]
fn encode_decode_round_trip() {
    let s = Skeleton::jasper();
    let mut rng = Rng(7);
    let jn = 23;
    let mean: Vec<[f32; 4]> = (0..jn).map(|_| [rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), rng.range(-0.5, 0.5)]).collect();
    let std: Vec<[f32; 4]> = (0..jn).map(|_| [rng.range(0.5, 2.0), rng.range(0.5, 2.0), rng.range(0.5, 2.0), rng.range(0.5, 2.0)]).collect();
    let codec = MotionCodec::new(&s, mean, std, 0.01).unwrap();
    let ms: Vec<Motion> = (0..3).map(|k| random_motion(&s, 16, 100 + k)).collect();
    let x = codec.encode(&ms).unwrap();
    let back = codec.decode(&x, 3, 16).unwrap();
    for (a, b) in ms.iter().zip(&back) {
        for (qa, qb) in a.rotations.iter().zip(&b.rotations) {
            assert!(qa.dot(*qb) > 1.0 - 1e-5);
        }
        for t in 0..16 {
            // the official convention drops the first frame's position (v[0] = 0)
            close(b.root_positions[t], a.root_positions[t] - a.root_positions[0], 1e-5);
        }
        for (ca, cb) in a.contacts.iter().zip(&b.contacts) {
            assert!((ca - cb).abs() < 1e-6, "{ca} vs {cb}");
        }
    }
}

#[test]
fn batch_decode_and_fk_match_the_serial_path() {
    // 256 motions x 64 frames on Jasper: the multi-threaded batch path returns the same motions, in order, as
    // decoding / FK one motion at a time. (Timing: benches/fk_decode.rs; wall time is only printed here.)
    let s = Skeleton::jasper();
    let codec = MotionCodec::identity(&s, 0.01);
    let mut rng = Rng(3);
    let len = 4 * 23 * 64;
    let x: Vec<f32> = (0..256 * len).map(|_| rng.range(-1.0, 1.0)).collect();
    let t0 = std::time::Instant::now();
    let ms = codec.decode(&x, 256, 64).unwrap();
    let pos = modi_motion::fk_batch(&s, &ms).unwrap();
    println!("decode + FK of 256 x 64 frames (test profile): {:.2} ms", t0.elapsed().as_secs_f64() * 1e3);
    assert_eq!(pos.len(), 256);
    for b in [0, 17, 100, 255] {
        let one = codec.decode(&x[b * len..(b + 1) * len], 1, 64).unwrap().pop().unwrap();
        assert_eq!(one, ms[b], "motion {b}");
        assert_eq!(fk_positions(&s, &one).unwrap(), pos[b], "FK of motion {b}");
    }
}
