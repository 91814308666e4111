//! `sahbvh soak`, briefly, on both backends: every phase size built, the trees valid and equal
//! to a fresh builder's, memory checked after the warm-up, the JSON report complete.

use super::cli::{run, stderr, stdout};

/// Phases of one build each, so 13 builds cover the warm-up cycle, the post-warm-up cycle and
/// a later one (the memory check needs all three) on any machine speed.
fn soak(backend: &str, scene: &str) -> serde_json::Value {
    let o = run(&[
        "soak",
        scene,
        "--backend",
        backend,
        "--seconds",
        "600",
        "--max-builds",
        "13",
        "--resize-every",
        "1",
        "--validate-every",
        "1",
        "--json",
    ]);
    let out = stdout(&o);
    assert!(o.status.success(), "{}\n{out}", stderr(&o));
    let report: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    for key in [
        "builds",
        "builds_per_s",
        "invalid_trees",
        "mismatched_trees",
        "rss_start_mib",
        "rss_end_mib",
        "rss_peak_mib",
    ] {
        assert!(report.get(key).is_some(), "no `{key}` in {report}");
    }
    assert_eq!(report["builds"], 13, "{report}");
    assert_eq!(report["validated"], 13, "{report}");
    assert_eq!(report["invalid_trees"], 0, "{report}");
    // Every phase start except the final build is compared with a fresh builder.
    assert_eq!(report["phase_checks"], 12, "{report}");
    assert_eq!(report["mismatched_trees"], 0, "{report}");
    assert_eq!(report["memory_checked"], true, "{report}");
    assert_eq!(report["ok"], true, "{report}");
    // Builds 1-13 of one-build phases fall in cycles 0-3: one peak per cycle.
    assert_eq!(
        report["rss_cycle_peaks_mib"].as_array().map(Vec::len),
        Some(4),
        "{report}"
    );
    let seconds = report["seconds"].as_f64().unwrap();
    let parts: f64 = ["build_seconds", "fresh_check_seconds", "validate_seconds"]
        .iter()
        .map(|k| {
            report[*k]
                .as_f64()
                .unwrap_or_else(|| panic!("no `{k}` in {report}"))
        })
        .sum();
    assert!(parts > 0.0 && parts <= seconds, "{report}");
    if cfg!(all(target_os = "linux", target_env = "gnu")) {
        // glibc reports the heap in use, and the check is made on it.
        assert_eq!(report["memory_measure"], "heap", "{report}");
        let (warm, late) = (
            report["heap_warm_mib"].as_f64().unwrap(),
            report["heap_late_peak_mib"].as_f64().unwrap(),
        );
        assert!(warm > 0.0 && late > 0.0, "{report}");
        assert_eq!(
            report["heap_cycle_peaks_mib"].as_array().map(Vec::len),
            Some(4),
            "{report}"
        );
    }
    let (end, peak) = (
        report["rss_end_mib"].as_f64().unwrap(),
        report["rss_peak_mib"].as_f64().unwrap(),
    );
    assert!(end > 0.0 && end <= peak, "{report}");
    report
}

#[test]
fn short_cpu_soak() {
    let report = soak("cpu", "sphere:3000");
    assert!(report.get("gpu_buffer_bytes_start").is_none(), "{report}");
}

#[test]
fn short_gpu_soak() {
    // Without an adapter the command fails with the GPU error: skipped like the GPU tests.
    let probe = run(&[
        "soak",
        "sphere:300",
        "--backend",
        "gpu",
        "--max-builds",
        "1",
    ]);
    if !probe.status.success() {
        let err = stderr(&probe);
        if std::env::var("SAHBVH_REQUIRE_GPU").as_deref() == Ok("1") {
            panic!("SAHBVH_REQUIRE_GPU=1 but the GPU soak failed: {err}");
        }
        sahbvh_tests::skip("short_gpu_soak", &err);
        return;
    }
    let report = soak("gpu", "sphere:300");
    let (start, end) = (
        report["gpu_buffer_bytes_start"].as_u64().unwrap(),
        report["gpu_buffer_bytes_end"].as_u64().unwrap(),
    );
    // The grown phase (3n/2 triangles, twice the vertices) made the builder reallocate.
    assert!(start > 0 && end > start, "{report}");
    assert_eq!(
        report["gpu_buffer_bytes_warm"].as_u64(),
        Some(end),
        "{report}"
    );
    // Allocated for the first size and again for the grown one, never after.
    assert_eq!(report["gpu_buffer_allocations"], 2, "{report}");
    let compiled = report["gpu_kernels_compiled"].as_u64().unwrap();
    assert!(compiled > 0, "{report}");
}

#[test]
fn soak_refuses_bad_arguments_by_name() {
    for (args, expected) in [
        (&["--seconds", "inf"][..], "--seconds must be"),
        (&["--resize-every", "0"][..], "--resize-every"),
        (&["--max-growth", "NaN"][..], "--max-growth"),
    ] {
        let o = run(&[&["soak", "sphere:300"][..], args].concat());
        assert!(!o.status.success(), "{args:?} accepted");
        assert!(
            stderr(&o).contains(expected),
            "{args:?}: `{expected}` not in {}",
            stderr(&o)
        );
    }
}
