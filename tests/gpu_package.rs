//! The real-GPU check package, packed and run as on a bare GPU machine: `benches/gpu-pack.sh`
//! packs the `sahbvh` binary of this test build (no second build profile: the shipping profile
//! is packed only when asked, outside the tests), the Vulkan loader and two scenes into a
//! temporary folder; a copy of it in an empty folder runs `run.sh` with nothing but
//! `PATH=/usr/bin:/bin` in its environment, on whatever Vulkan adapter is here (lavapipe in
//! CI). The JSON it writes must hold every part's figures, name the packaged loader and the ICD,
//! and say that every tree is the CPU's.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The `sahbvh` binary of this test build (see `cli.rs`: built once through escargot).
fn sahbvh_binary() -> PathBuf {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../runtime/Cargo.toml");
    escargot::CargoBuild::new()
        .manifest_path(manifest)
        .package("sahbvh")
        .bin("sahbvh")
        .current_release()
        .run()
        .expect("building the sahbvh binary")
        .path()
        .to_path_buf()
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Whether the test can run here; `None` after a loud skip (or a panic under
/// `SAHBVH_REQUIRE_GPU=1`, where a missing adapter or apt-get is a failure).
fn prerequisites(test: &str) -> Option<PathBuf> {
    let required = std::env::var("SAHBVH_REQUIRE_GPU").as_deref() == Ok("1");
    let missing = |why: String| {
        assert!(!required, "{test}: SAHBVH_REQUIRE_GPU=1 but {why}");
        sahbvh_tests::skip(test, &why);
    };
    let Some(scenes) = sahbvh_tests::shared_scenes() else {
        sahbvh_tests::skip(test, "../shared/scenes is absent");
        return None;
    };
    if Command::new("apt-get").arg("--version").output().is_err() {
        missing("apt-get (which downloads the Vulkan loader package) is not installed".into());
        return None;
    }
    if let Err(e) = sahbvh::gpu::GpuContext::new() {
        missing(format!("no GPU adapter: {e}"));
        return None;
    }
    Some(scenes)
}

fn run(cmd: &mut Command, what: &str) -> (bool, String) {
    let o = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.success(), text)
}

/// Packs the test binary with the Cornell box and the bunny into `dir`.
fn pack(dir: &Path, shared: &Path) -> String {
    let scenes = dir.with_file_name("scenes-for-pack");
    std::fs::create_dir_all(&scenes).unwrap();
    for s in ["cornell-box", "bunny"] {
        std::os::unix::fs::symlink(shared.join(s), scenes.join(s)).unwrap();
    }
    let (ok, out) = run(
        Command::new(repo().join("benches/gpu-pack.sh"))
            .arg(dir)
            .env("SAHBVH_BIN", sahbvh_binary())
            .env("SCENES_DIR", &scenes),
        "gpu-pack.sh",
    );
    assert!(ok, "gpu-pack.sh failed:\n{out}");
    out
}

/// Runs `run.sh` of a copy of `pack` in an empty folder, with only PATH in the environment
/// plus `vars`; returns success, the output and the folder it wrote its report into.
fn run_copy(pack: &Path, vars: &[(&str, &str)]) -> (bool, String, PathBuf, tempfile::TempDir) {
    let empty = tempfile::tempdir().unwrap();
    let copy = empty.path().join("pack");
    let (ok, out) = run(
        Command::new("cp").arg("-a").arg(pack).arg(&copy),
        "copying the package",
    );
    assert!(ok, "cp: {out}");
    let mut cmd = Command::new(copy.join("run.sh"));
    cmd.arg("out")
        .current_dir(empty.path())
        .env_clear()
        .env("PATH", "/usr/bin:/bin");
    for (k, v) in vars {
        cmd.env(k, v);
    }
    let (ok, out) = run(&mut cmd, "run.sh");
    let report = empty.path().join("out");
    (ok, out, report, empty)
}

fn json(report: &Path, out: &str) -> Value {
    let text = std::fs::read_to_string(report.join("gpu-check.json"))
        .unwrap_or_else(|e| panic!("no gpu-check.json in {}: {e}\n{out}", report.display()));
    serde_json::from_str(&text).expect("gpu-check.json is JSON")
}

fn rows<'a>(j: &'a Value, part: &str) -> &'a Vec<Value> {
    j[part]
        .as_array()
        .unwrap_or_else(|| panic!("`{part}` is not an array in {j}"))
}

fn positive(row: &Value, field: &str) -> f64 {
    let v = row[field]
        .as_f64()
        .unwrap_or_else(|| panic!("`{field}` is not a number in {row}"));
    assert!(v > 0.0 && v.is_finite(), "`{field}` = {v} in {row}");
    v
}

#[test]
fn the_package_runs_with_nothing_installed_and_reports_every_part() {
    let test = "gpu_package::the_package_runs_with_nothing_installed_and_reports_every_part";
    let Some(shared) = prerequisites(test) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("pack");
    let packed = pack(&dir, &shared);
    assert!(packed.contains(" MiB ("), "the size is printed:\n{packed}");
    for f in ["run.sh", "bin/sahbvh", "glibc-needed", "PACKAGE"] {
        assert!(dir.join(f).is_file(), "{f} missing from the package");
    }
    let debs: Vec<String> = std::fs::read_dir(dir.join("debs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        debs.iter().any(|d| d.starts_with("libvulkan1_")),
        "{debs:?}"
    );

    let (ok, out, report, _keep) = run_copy(
        &dir,
        &[
            ("SCENES", "cornell-box,bunny"),
            ("CONFIGS", "paper"),
            ("WARM", "1"),
            ("FRAMES", "2"),
            ("FRAME_SCENES", "cornell-box"),
            ("TRACE_SCENES", "cornell-box"),
            ("SIZE", "32x24"),
        ],
    );
    assert!(ok, "run.sh failed:\n{out}");
    assert!(out.contains("adapter: "), "the adapter is printed:\n{out}");
    let j = json(&report, &out);
    assert_eq!(j["format"], "sahbvh-gpu-check-v2");
    assert_eq!(j["finished"], true, "{out}");
    assert_eq!(j["all_identical"], true, "{out}");
    assert_eq!(rows(&j, "errors").len(), 0, "{out}");
    assert!(!j["adapter"]["name"].as_str().unwrap().is_empty());
    // The loader the process mapped is the one unpacked from the package, not the system's.
    let loader = j["environment"]["loader_in_use"].as_str().unwrap_or("");
    assert!(
        loader.contains("/sahbvh-gpu-check.") && loader.contains("libvulkan.so"),
        "loader in use: `{loader}`\n{out}"
    );
    let icd = j["environment"]["icd"].as_str().unwrap_or("");
    if j["adapter"]["driver"] == "llvmpipe" {
        assert!(icd.contains("lvp_icd"), "icd: `{icd}`");
    }

    let diff = rows(&j, "diff");
    for scene in ["cornell-box", "bunny"] {
        for planning in ["host", "gpu"] {
            assert!(
                diff.iter().any(|r| r["scene"] == scene
                    && r["planning"] == planning
                    && r["identical"] == true),
                "no identical {scene} / {planning} row in {diff:?}"
            );
        }
    }
    let extremes = rows(&j, "extremes");
    assert!(
        extremes
            .iter()
            .any(|r| r["scene"] == "soup_subnormal_1e-39"),
        "{extremes:?}"
    );
    let builds = rows(&j, "builds");
    assert_eq!(
        builds.len(),
        4,
        "two scenes, two planning modes: {builds:?}"
    );
    for b in builds {
        positive(b, "warm_median_ms");
        positive(b, "cold_ms");
        // The Cornell box (36 triangles) is one small subtree: no breadth-first level.
        if b["scene"] == "cornell-box" {
            assert_eq!(b["levels"], 0, "{b}");
        } else {
            positive(b, "levels");
        }
        positive(b, "dispatches");
        positive(b, "host_waits");
        positive(b, "upload_median_ms");
    }
    let stages = rows(&j, "stages");
    assert_eq!(stages.len(), 2, "{stages:?}");
    if j["adapter"]["timestamps"] == true {
        assert!(
            stages.iter().all(|r| r["source"] == "gpu_timestamps"),
            "{stages:?}"
        );
        positive(&stages[1], "gpu_total_ms");
    }
    let validation = rows(&j, "indirect_validation");
    assert_eq!(validation.len(), 2, "{validation:?}");
    for r in validation {
        positive(r, "off_median_ms");
        positive(r, "on_median_ms");
    }
    let frames = rows(&j, "frames");
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0]["frames"], 2);
    positive(&frames[0], "frame_median_ms");
    // The frame loop traces the default layout, collapsed on the GPU every frame.
    assert_eq!(frames[0]["trace_bvh"], "wide8");
    positive(&frames[0], "collapse_median_ms");
    let tracing = rows(&j, "tracing");
    let kinds: Vec<String> = tracing
        .iter()
        .map(|r| {
            format!(
                "{} {}",
                r["trace_bvh"].as_str().unwrap(),
                r["rays_kind"].as_str().unwrap()
            )
        })
        .collect();
    let want: Vec<String> = ["binary", "wide4", "wide8"]
        .iter()
        .flat_map(|l| ["primary", "shadow", "incoherent"].map(|k| format!("{l} {k}")))
        .collect();
    assert_eq!(kinds, want);
    for r in tracing {
        positive(r, "mrays_per_s");
    }
    let md = std::fs::read_to_string(report.join("gpu-check.md")).unwrap();
    let card = j["adapter"]["name"].as_str().unwrap();
    assert!(md.starts_with(&format!("### GPU check: {card}")), "{md}");
    for table in [
        "#### 1. ",
        "#### 1b. ",
        "#### 2. ",
        "#### 2b. ",
        "#### 4. ",
        "#### 5. ",
    ] {
        assert!(md.contains(table), "no `{table}` table in\n{md}");
    }

    // A cap that leaves (almost) no time: the parts after it are skipped with a message, and the
    // report still comes out whole.
    let (_, out, report, _keep) = run_copy(
        &dir,
        &[
            ("LIMIT_S", "16"),
            ("SCENES", "cornell-box"),
            ("FRAME_SCENES", "cornell-box"),
            ("TRACE_SCENES", "cornell-box"),
        ],
    );
    let j = json(&report, &out);
    let skipped = rows(&j, "skipped");
    assert!(
        skipped
            .iter()
            .any(|s| s.as_str().unwrap().contains("(--limit-s) was reached")),
        "{skipped:?}\n{out}"
    );
    assert_eq!(j["finished"], true, "{out}");
}
