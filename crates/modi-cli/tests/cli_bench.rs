//! `modi bench` end to end on the small golden model: the machine line names the CPU and its kernel ISA, every
//! supported CPU kernel path gets a row, the official `--conv3fast` PyTorch row is measured, medians over rounds, the
//! ratio line compares against the fastest official path, and `--machine` prints positive bandwidth and FMA peaks.
//! (Timings themselves are not asserted: speed is shown by running the benchmark, not by tests.)

use std::path::Path;
use std::process::Command;

use modi::core::cpu::Isa;

#[test]
fn bench_reports_machine_kernel_paths_official_baseline_and_roofline() {
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/model_small.safetensors");
    let out = Command::new(env!("CARGO_BIN_EXE_modi"))
        .args(["bench", "--model"])
        .arg(&model)
        .args(["--batches", "1,3", "--seconds", "0.01", "--rounds", "3", "--backends", "cpu,torch-fast,torch"])
        .args(["--cpu-isa", "all", "--machine", "--profile"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}");
    assert!(out.status.success(), "bench failed: {}", String::from_utf8_lossy(&out.stderr));
    let machine = text.lines().next().unwrap();
    assert!(machine.starts_with("machine: ") && machine.contains(&format!("kernel ISA {}", Isa::detect().name())), "{machine}");
    for isa in Isa::supported() {
        for b in [1, 3] {
            let row = format!("cpu ({}, ", isa.name());
            assert!(
                text.lines().any(|l| l.starts_with(&row) && l.split_whitespace().rev().nth(2) == Some(&b.to_string())),
                "no row for {} at B = {b}",
                isa.name()
            );
        }
    }
    for label in ["pytorch official --conv3fast (cpu)", "pytorch official --conv3 (cpu)"] {
        let rows: Vec<&str> = text.lines().filter(|l| l.starts_with(label)).collect();
        assert_eq!(rows.len(), 2, "{label}: {rows:?}");
        assert!(rows.iter().all(|r| !r.contains("unavailable")), "{rows:?}");
    }
    assert!(text.contains("(median of 3 rounds)"));
    let ratio = text.lines().find(|l| l.contains("vs the fastest official path")).expect("ratio line");
    assert!(ratio.contains("B = 1: ") && ratio.contains("B = 3: "), "{ratio}");
    let roof = text.lines().find(|l| l.starts_with("memory bandwidth: ")).expect("roofline line");
    let numbers: Vec<f64> = roof.split_whitespace().filter_map(|w| w.parse::<f64>().ok()).collect();
    assert!(numbers.iter().filter(|&&x| x > 0.0).count() >= 3, "{roof}");
    assert!(text.lines().any(|l| l.starts_with("B = 1 floor: ")));
    assert!(text.lines().any(|l| l.contains("% of the FMA peak")));
    // --profile: one block per kernel path and batch, one line per level of the model (5 for the small golden
    // model), each followed by one line per layer of that level (18 in all)
    for isa in Isa::supported() {
        let head = format!("profile cpu ({}) B = 1: ", isa.name());
        let at = text.lines().position(|l| l.starts_with(&head)).unwrap_or_else(|| panic!("no {head}"));
        let block: Vec<&str> = text.lines().skip(at + 1).take_while(|l| l.starts_with("  ")).collect();
        let (levels, layers): (Vec<&str>, Vec<&str>) = block.iter().partition(|l| l.starts_with("  level "));
        assert_eq!(levels.len(), 5, "{levels:?}");
        assert!(levels.iter().all(|l| l.contains("GFLOP/s") && l.contains("% of peak")), "{levels:?}");
        assert_eq!(layers.len(), 18, "{layers:?}");
        assert!(layers.iter().all(|l| l.contains(" MB ") && l.contains("GB/s of weights")), "{layers:?}");
    }
}

#[test]
fn bench_refuses_unknown_or_unsupported_kernel_paths() {
    for (isa, want) in [("sse9", "unknown \"sse9\""), ("avx512", "cannot run it")] {
        if isa == "avx512" && Isa::Avx512.is_supported() {
            continue; // nothing to refuse on an AVX-512 machine
        }
        let out = Command::new(env!("CARGO_BIN_EXE_modi")).args(["bench", "--backends", "cpu", "--cpu-isa", isa]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains("--cpu-isa") && err.contains(want), "{err}");
    }
}
