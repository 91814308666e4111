//! The `sahbvh` binary, run as a user runs it.
//!
//! The binary is built once per test run ([`sahbvh_tests::sahbvh_command`]).

use std::process::{Command, Output};

fn sahbvh() -> Command {
    sahbvh_tests::sahbvh_command(sahbvh_tests::Target::Bin("sahbvh"))
}

pub(crate) fn run(args: &[&str]) -> Output {
    sahbvh().args(args).output().expect("running sahbvh")
}

pub(crate) fn stdout(o: &Output) -> String {
    String::from_utf8(o.stdout.clone()).unwrap()
}

pub(crate) fn stderr(o: &Output) -> String {
    String::from_utf8(o.stderr.clone()).unwrap()
}

#[test]
fn default_scene_text_report() {
    let o = run(&["build", "--backend", "cpu"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for expected in [
        "scene       cornell-box (bundled default): 4036 triangles (0 degenerate, kept), 10 materials",
        "builder     binned SAH on cpu (rayon), ",
        " threads, config bins=16,leaf=2,max_leaf=8,",
        "(K_T=1, K_I=1, normalised by root area)",
        "Mtris/s",
    ] {
        assert!(out.contains(expected), "missing `{expected}` in:\n{out}");
    }
    let digest = sahbvh_tests::tree_digest(
        &sahbvh::build(
            &sahbvh::Scene::load("default").unwrap().mesh(),
            &sahbvh::BuildConfig::default(),
            sahbvh::Backend::Cpu,
        )
        .unwrap()
        .bvh,
    );
    let digest = digest
        .lines()
        .find_map(|l| l.strip_prefix("digest "))
        .unwrap();
    assert!(out.contains(&format!("digest {digest}")), "{out}");
}

#[test]
fn json_report_keys() {
    let o = run(&[
        "build",
        "sphere:2000",
        "--json",
        "--backend",
        "cpu",
        "--bins",
        "8",
        "--leaf-size",
        "2",
        "--repeat",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert_eq!(
        out.lines().count(),
        1,
        "one JSON object on one line:\n{out}"
    );
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    for key in [
        "backend",
        "triangles",
        "nodes",
        "leaves",
        "depth",
        "sah",
        "build_ms",
        "threads",
        "degenerate_triangles",
    ] {
        assert!(j.get(key).is_some(), "no `{key}` in {j}");
    }
    assert_eq!(j["triangles"], 2000);
    assert_eq!(j["backend"], "cpu (rayon)");
    assert_eq!(j["sah_cost_model"], "K_T=1, K_I=1, normalised by root area");
    assert!(
        j["config"]
            .as_str()
            .unwrap()
            .starts_with("bins=8,leaf=2,max_leaf=8,"),
        "--bins/--leaf-size override --config, the default's SAH leaves stay"
    );
    assert_eq!(j["max_leaf_size"].as_u64().map(|n| n <= 8), Some(true));
    assert_eq!(j["build_ms_runs"].as_array().unwrap().len(), 2);
    assert!(j["build_ms"].as_f64().unwrap() > 0.0 && j["threads"].as_u64().unwrap() >= 1);
}

#[test]
fn dump_tree_format() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("tree.json");
    let o = run(&[
        "build",
        "terrain:512:seed=3",
        "--backend",
        "cpu",
        "--dump-tree",
        dump.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&dump).unwrap()).unwrap();
    let mut keys: Vec<&str> = j.as_object().unwrap().keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(keys, ["format", "nodes", "prim_indices", "triangle_count"]);
    assert_eq!(j["format"], "sahbvh-tree-v1");
    assert_eq!(j["triangle_count"], 512);
    let report: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(
        j["nodes"].as_array().unwrap().len() as u64,
        report["nodes"].as_u64().unwrap()
    );
    let mut prims: Vec<u64> = j["prim_indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    prims.sort_unstable();
    assert!(prims.iter().copied().eq(0..512));
    let root = &j["nodes"][0];
    assert_eq!(root["left"], 1);
    assert_eq!(root["right"], 2);
}

#[test]
fn sweep_builder() {
    let o = run(&["build", "soup:3000", "--builder", "sweep", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(j["builder"], "sweep");
    let o = run(&[
        "build",
        "soup:3000",
        "--builder",
        "sweep",
        "--backend",
        "gpu",
    ]);
    assert_eq!(
        stderr(&o),
        "error: the sweep builder runs on the CPU only (use --backend cpu or auto)\n"
    );
}

#[test]
fn bad_input_is_one_error_line_and_a_failure_code() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n").unwrap();
    let missing = dir.path().join("missing.obj");
    let cases = [
        (
            vec!["build", bad.to_str().unwrap()],
            format!(
                "error: {}:4: vertex index 0 in `0`: OBJ indices start at 1: `f 1 2 0`\n",
                bad.display()
            ),
        ),
        (
            vec!["build", missing.to_str().unwrap()],
            format!("error: {}: cannot read: ", missing.display()),
        ),
        (
            vec!["build", "soup:0"],
            "error: scene spec `soup:0`: 0 triangles: soup takes 1 to 67108864\n".to_owned(),
        ),
        (
            vec!["build", "--bins", "1"],
            "error: invalid build parameter `bins` = 1: allowed 2..=64\n".to_owned(),
        ),
        (
            vec!["build", "--config", "bogus"],
            "error: invalid config string: unknown preset `bogus`".to_owned(),
        ),
    ];
    for (args, expected) in cases {
        let o = run(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let err = stderr(&o);
        assert!(
            err.starts_with(&expected),
            "{args:?}:\n got {err:?}\nwant {expected:?}"
        );
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(stdout(&o).is_empty());
    }
}

#[test]
fn codegen_writes_the_refinement_round_variants() {
    let dir = std::env::temp_dir().join(format!("sahbvh-cli-codegen-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let o = run(&[
        "codegen", "--bins", "16,12", "--tiers", "medium", "--refine", "1", "--out", out,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    for expected in [
        "bin.medium.b16.r1.wgsl",
        "partition.medium.b16.r1.wgsl",
        "bin.medium.b12.wgsl",
        "partition.medium.b12.wgsl",
    ] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} missing: {names:?}"
        );
    }
    // 12 bins cannot be refined; no stage but bin and partition has rounds.
    assert!(!names
        .iter()
        .any(|n| n.contains("b12.r") || n.contains("emit.medium.b16.r")));
    assert!(!names.iter().any(|n| n.contains(".r2")), "{names:?}");
    let manifest = std::fs::read_to_string(dir.join("manifest.json")).unwrap();
    assert!(manifest.contains("\"round\": 1"), "{manifest}");
    std::fs::remove_dir_all(&dir).unwrap();
    let o = run(&["codegen", "--refine", "4", "--out", out]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--refine 4"), "{}", stderr(&o));
}

#[test]
fn tune_ranks_bins_and_refinement_and_names_what_it_skips() {
    let o = run(&[
        "tune",
        "default",
        "--bins",
        "8,12",
        "--refine",
        "0,2",
        "--refine-from",
        "64,1K",
        "--repeats",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    // 8 bins with 0 and 2 rounds, 12 bins with 0, each refined from 64 and from 1024; 12
    // bins cannot be refined: named, skipped.
    let rows: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| rank"))
        .collect();
    assert_eq!(rows.len(), 6, "{out}");
    // The `refine from` column holds both values.
    for from in ["| 64 |", "| 1024 |"] {
        assert!(rows.iter().any(|r| r.contains(from)), "{out}");
    }
    assert!(
        stderr(&o).contains("skipping bins=12,") && stderr(&o).contains("refine=2"),
        "{}",
        stderr(&o)
    );
    let winner = out
        .lines()
        .find_map(|l| l.strip_prefix("winner: --config "))
        .unwrap();
    assert!(winner.contains("refine="), "{winner}");
}

/// Looking for a GPU on a headless machine prints nothing that reads like a failure: Mesa's
/// device-select layer used to probe Wayland and print "XDG_RUNTIME_DIR is invalid" twice.
#[test]
fn gpu_probe_without_a_display_is_quiet() {
    let o = sahbvh()
        .args(["build", "--backend", "auto"])
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("WAYLAND_DISPLAY")
        .env_remove("NODEVICE_SELECT")
        .output()
        .expect("running sahbvh");
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
}
