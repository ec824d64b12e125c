//! CPU-only checks of the WGSL sources: every compute shader in `shaders/` parses and validates with naga and stays
//! within the WebGPU default limits (workgroup size, storage buffers per stage, workgroup memory); the app's render
//! shader validates with its vertex/fragment entry points; the set of files on disk (sub-folders included) equals the
//! crate's shader registry. Whether `shaders/generated/` is up to date is `cargo xtask codegen --check`'s job (run
//! by `cargo xtask test`).

use std::collections::BTreeSet;
use std::path::PathBuf;

fn shader_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("shaders")
}

#[test]
fn every_shader_validates_with_naga_within_default_limits() {
    let limits = wgpu::Limits::default();
    // A kernel with `override WORKGROUP` is checked at each workgroup size modi-gpu gives it (naga leaves an
    // unresolved override's size at 1): the override becomes a constant of that value.
    const OVERRIDE: &str = "override WORKGROUP: u32 = 64u;";
    let mut overridden = 0;
    for s in modi_gpu::shaders::ALL.iter().chain(modi_gpu::shaders::MORE_ENTRIES) {
        let sizes: Vec<Option<u32>> =
            if s.source.contains(OVERRIDE) { modi_gpu::shaders::WORKGROUP_SIZES.iter().map(|&v| Some(v)).collect() } else { vec![None] };
        if s.source.contains("override WORKGROUP") {
            assert!(s.source.contains(OVERRIDE), "{}: WORKGROUP must be declared exactly as `{OVERRIDE}`", s.file);
            overridden += 1;
        }
        for size in sizes {
            let owned = match size {
                Some(v) => s.source.replace(OVERRIDE, &format!("const WORKGROUP: u32 = {v}u;")),
                None => s.source.to_string(),
            };
            let source = owned.as_str();
            let module =
                naga::front::wgsl::parse_str(source).unwrap_or_else(|e| panic!("{}: {}", s.file, e.emit_to_string_with_path(source, s.file)));
            let mut validator = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty());
            validator.validate(&module).unwrap_or_else(|e| panic!("{}: {}", s.file, e.emit_to_string_with_path(source, s.file)));
            let ep = module.entry_points.iter().find(|e| e.name == s.entry).unwrap_or_else(|| panic!("{}: no entry {}", s.file, s.entry));
            assert_eq!(ep.stage, naga::ShaderStage::Compute, "{}", s.file);
            let [x, y, z] = ep.workgroup_size;
            if let Some(v) = size
                && s.entry == "main"
            {
                assert_eq!([x, y, z], [v, 1, 1], "{}: WORKGROUP = {v} not applied", s.file);
            }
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
            println!("{} ({}): ok ({storage} storage buffers, {shared_bytes} B workgroup memory, workgroup {x})", s.file, s.entry);
        }
    }
    // The conv variants, demod and linear.
    assert!(overridden >= modi_gpu::shaders::CONV.len() + 2, "only {overridden} shaders declare WORKGROUP");
}

/// Every `.wgsl` below `dir`, as paths relative to it with `/` separators.
fn wgsl_files(dir: &std::path::Path, prefix: &str, out: &mut BTreeSet<String>) {
    for e in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())).flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let path = e.path();
        if path.is_dir() {
            wgsl_files(&path, &format!("{prefix}{name}/"), out);
        } else if name.ends_with(".wgsl") {
            out.insert(format!("{prefix}{name}"));
        }
    }
}

#[test]
fn render_shaders_validate_with_their_entry_points() {
    for s in modi_gpu::shaders::RENDER {
        let module =
            naga::front::wgsl::parse_str(s.source).unwrap_or_else(|e| panic!("{}: {}", s.file, e.emit_to_string_with_path(s.source, s.file)));
        let mut validator = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty());
        validator.validate(&module).unwrap_or_else(|e| panic!("{}: {}", s.file, e.emit_to_string_with_path(s.source, s.file)));
        for &(vs, fs) in s.pipelines {
            for (entry, stage) in [(vs, naga::ShaderStage::Vertex), (fs, naga::ShaderStage::Fragment)] {
                let ep = module.entry_points.iter().find(|e| e.name == entry).unwrap_or_else(|| panic!("{}: no entry {entry}", s.file));
                assert_eq!(ep.stage, stage, "{}: {entry}", s.file);
            }
        }
        assert_eq!(module.entry_points.len(), 2 * s.pipelines.len(), "{}: every entry point belongs to a registered pipeline", s.file);
        println!("{}: ok ({} pipelines)", s.file, s.pipelines.len());
    }
}

#[test]
fn registry_matches_the_files_on_disk() {
    let mut on_disk = BTreeSet::new();
    wgsl_files(&shader_dir(), "", &mut on_disk);
    let sources: Vec<(&str, &str)> =
        modi_gpu::shaders::ALL.iter().map(|s| (s.file, s.source)).chain(modi_gpu::shaders::RENDER.iter().map(|s| (s.file, s.source))).collect();
    let registered: BTreeSet<String> = sources.iter().map(|s| s.0.to_string()).collect();
    assert_eq!(registered.len(), sources.len(), "a shader is registered twice");
    assert_eq!(on_disk, registered, "shaders/ on disk vs the registry in crates/modi-gpu/src/shaders.rs");
    for (file, source) in sources {
        let disk = std::fs::read_to_string(shader_dir().join(file)).expect("read shader");
        assert_eq!(disk, source, "{file}: embedded source differs from the file (rebuild)");
    }
    let generated = on_disk.iter().filter(|f| f.starts_with("generated/")).count();
    assert_eq!(generated, modi_gpu::shaders::CONV.len(), "shaders/generated/ holds exactly the registered conv variants");
    println!("{} shaders registered ({generated} generated, {} render)", registered.len(), modi_gpu::shaders::RENDER.len());
}
