//! Convert a BVH to the edge representation and write a skinned `.glb`, a re-exported `.bvh`, a `.png` contact
//! sheet, and print the motion statistics.
//!
//! Usage: `cargo run -p modi-motion --example bvh_preview -- INPUT.bvh OUT_PREFIX [FOOT_NAME...]`

use modi_motion::bvh::{Bvh, BvhImportOptions, BvhWriteOptions, bvh_to_motion, write_bvh};
use modi_motion::render::{RenderOptions, render_png};
use modi_motion::stats::{StatsOptions, motion_stats};
use modi_motion::{Clip, GltfOptions, write_gltf};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        return Err("usage: bvh_preview INPUT.bvh OUT_PREFIX [FOOT_NAME...]".into());
    }
    let bvh = Bvh::read(&PathBuf::from(&args[0]))?;
    let opts = BvhImportOptions { feet: args[2..].to_vec(), ..Default::default() };
    let (skel, motion) = bvh_to_motion(&bvh, &opts)?;
    let out = |ext: &str| PathBuf::from(format!("{}.{ext}", args[1]));
    write_gltf(&out("glb"), &skel, &[Clip { name: "clip", motion: &motion }], &GltfOptions::default())?;
    write_bvh(&out("bvh"), &skel, &motion, &BvhWriteOptions::default())?;
    render_png(&out("png"), &skel, &motion, &RenderOptions::default())?;
    println!("{} joints, {} frames at {} fps", skel.len(), motion.frames, skel.fps);
    println!("{:#?}", motion_stats(&skel, &motion, &StatsOptions::default())?);
    Ok(())
}
