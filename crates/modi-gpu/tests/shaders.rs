//! CPU-only checks of the WGSL sources: every file in `shaders/` parses and validates with naga, stays within the
//! WebGPU default limits (workgroup size, storage buffers per stage, workgroup memory), and the set of files on disk
//! equals the crate's shader registry.

use std::collections::BTreeSet;
use std::path::PathBuf;

fn shader_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shaders")
}

#[test]
fn every_shader_validates_with_naga_within_default_limits() {
    let limits = wgpu::Limits::default();
    for s in modi_gpu::shaders::ALL {
        let module = naga::front::wgsl::parse_str(s.source)
            .unwrap_or_else(|e| panic!("{}: {}", s.file, e.emit_to_string_with_path(s.source, s.file)));
        let mut validator = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty());
        validator
            .validate(&module)
            .unwrap_or_else(|e| panic!("{}: {}", s.file, e.emit_to_string_with_path(s.source, s.file)));
        let ep = module.entry_points.iter().find(|e| e.name == s.entry).unwrap_or_else(|| panic!("{}: no entry {}", s.file, s.entry));
        assert_eq!(ep.stage, naga::ShaderStage::Compute, "{}", s.file);
        let [x, y, z] = ep.workgroup_size;
        assert!(x * y * z <= limits.max_compute_invocations_per_workgroup, "{}: workgroup {x}x{y}x{z}", s.file);
        let mut storage = 0;
        let mut shared_bytes = 0u32;
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).expect("layout");
        for (_, var) in module.global_variables.iter() {
            match var.space {
                naga::AddressSpace::Storage { .. } => storage += 1,
                naga::AddressSpace::WorkGroup => shared_bytes += layouter[var.ty].size,
                _ => {}
            }
        }
        assert!(storage <= limits.max_storage_buffers_per_shader_stage, "{}: {storage} storage buffers", s.file);
        assert!(shared_bytes <= limits.max_compute_workgroup_storage_size, "{}: {shared_bytes} B workgroup memory", s.file);
        println!("{}: ok ({storage} storage buffers, {shared_bytes} B workgroup memory, workgroup {x})", s.file);
    }
}

#[test]
fn registry_matches_the_files_on_disk() {
    let on_disk: BTreeSet<String> = std::fs::read_dir(shader_dir())
        .expect("shaders/ folder")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    let registered: BTreeSet<String> = modi_gpu::shaders::ALL.iter().map(|s| s.file.to_string()).collect();
    assert_eq!(registered.len(), modi_gpu::shaders::ALL.len(), "a shader is registered twice");
    assert_eq!(on_disk, registered, "shaders/ on disk vs the registry in crates/modi-gpu/src/shaders.rs");
    for s in modi_gpu::shaders::ALL {
        let disk = std::fs::read_to_string(shader_dir().join(s.file)).expect("read shader");
        assert_eq!(disk, s.source, "{}: embedded source differs from the file (rebuild)", s.file);
    }
}

#[test]
fn generated_conv_shaders_match_their_generator() {
    let out = tempfile::tempdir().expect("temp dir");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("gen/gen_conv_shaders.py");
    let status = match std::process::Command::new("python3").arg(&script).arg(out.path()).output() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("\n!!!!!!!! SKIPPING generator check: python3 not runnable ({e})\n");
            return;
        }
    };
    assert!(status.status.success(), "generator failed: {}", String::from_utf8_lossy(&status.stderr));
    let mut n = 0;
    for entry in std::fs::read_dir(out.path()).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name().to_string_lossy().into_owned();
        let want = std::fs::read_to_string(entry.path()).unwrap();
        let have = std::fs::read_to_string(shader_dir().join(&name)).unwrap_or_default();
        assert_eq!(have, want, "shaders/{name} differs from gen/gen_conv_shaders.py's output: rerun the generator");
        n += 1;
    }
    assert_eq!(n, modi_gpu::shaders::CONV.len(), "the generator writes every conv variant");
}
