//! Input no builder may build from, and parameters no build may run with: each is refused with
//! an error that names the cause (which triangle, which vertex, which field), and nothing
//! panics on the way.

use sahbvh::kernels::mesh::MAX_TRIANGLES;
use sahbvh::kernels::MeshError;
use sahbvh::{Backend, BuildConfig, TriangleMesh};
use sahbvh_tests::soup::{self, Soup};

/// The error every CPU entry point gives for `mesh` and `config`: the user-facing build
/// (`sahbvh::build` on the CPU and on `Auto`, which falls back to the CPU without an adapter),
/// the binned executor itself, and the sweep. All must refuse, with the same message.
fn refusal(mesh: &TriangleMesh, config: &BuildConfig) -> String {
    let api = sahbvh::build(mesh, config, Backend::Cpu)
        .expect_err("sahbvh::build (cpu) accepted bad input")
        .to_string();
    let binned = sahbvh_cpu::build(mesh, config)
        .expect_err("binned build accepted bad input")
        .to_string();
    let sweep = sahbvh_cpu::sweep::build(mesh, config)
        .expect_err("sweep build accepted bad input")
        .to_string();
    assert_eq!(api, binned, "same message from every entry point");
    assert_eq!(api, sweep, "same message from every entry point");
    api
}

fn soup_with(mut s: Soup, vertex: usize, axis: usize, value: f32) -> Soup {
    s.positions[vertex][axis] = value;
    s
}

#[test]
fn non_finite_coordinates_name_triangle_vertex_and_axis() {
    let base = soup::random(50, 3, 1.0, 0.1);
    // Triangle 17's vertices are positions 51..54; corner 1 is position 52.
    for (value, shown) in [
        (f32::NAN, "NaN"),
        (f32::INFINITY, "inf"),
        (f32::NEG_INFINITY, "-inf"),
    ] {
        let s = soup_with(base.clone(), 52, 2, value);
        assert_eq!(
            refusal(&s.mesh(), &BuildConfig::paper()),
            format!("triangle 17, vertex 1 (position 52): coordinate z is not finite ({shown})")
        );
    }
    // A NaN that no triangle uses is not an error: unused vertices are never read.
    let mut s = base.clone();
    s.positions.push([f32::NAN; 3]);
    sahbvh::build(&s.mesh(), &BuildConfig::paper(), Backend::Cpu).unwrap();
}

#[test]
fn the_first_offender_is_named() {
    let mut s = soup::random(10, 4, 1.0, 0.1);
    s.positions[29][0] = f32::NAN; // triangle 9
    s.positions[7][1] = f32::INFINITY; // triangle 2, corner 1
    assert_eq!(
        refusal(&s.mesh(), &BuildConfig::paper()),
        "triangle 2, vertex 1 (position 7): coordinate y is not finite (inf)"
    );
}

#[test]
fn out_of_range_indices_are_refused() {
    let mut s = soup::random(10, 5, 1.0, 0.1);
    s.triangles[6][2] = 30;
    assert_eq!(
        refusal(&s.mesh(), &BuildConfig::paper()),
        "triangle 6: vertex index 30 out of range (the scene has 30 vertices)"
    );
    s.triangles[6][2] = u32::MAX;
    assert_eq!(
        refusal(&s.mesh(), &BuildConfig::paper()),
        "triangle 6: vertex index 4294967295 out of range (the scene has 30 vertices)"
    );
    // Triangles but no vertices at all.
    let t = [[0u32, 0, 0]];
    assert_eq!(
        refusal(&TriangleMesh::new(&[], &t), &BuildConfig::paper()),
        "triangle 0: vertex index 0 out of range (the scene has 0 vertices)"
    );
}

#[test]
fn an_empty_scene_is_refused() {
    let p = [[0.0f32; 3]; 3];
    for positions in [&p[..], &[]] {
        let mesh = TriangleMesh::new(positions, &[]);
        assert_eq!(mesh.check(), Err(MeshError::Empty));
        assert_eq!(
            refusal(&mesh, &BuildConfig::paper()),
            "the scene has no triangles"
        );
    }
}

#[test]
fn the_triangle_limit_is_stated() {
    // Building 2^31 triangles needs far more memory than a test has; the check's boundary
    // is unit-tested in sahbvh-kernels. Here: the error reads well and names the limit.
    let e = MeshError::TooMany(MAX_TRIANGLES + 5).to_string();
    assert!(
        e.starts_with("2147483653 triangles: at most 2147483648"),
        "{e}"
    );
}

/// Each invalid config with the field its error must name.
fn invalid_configs() -> Vec<(BuildConfig, &'static str)> {
    let p = BuildConfig::paper();
    vec![
        (BuildConfig { bins: 0, ..p }, "`bins` = 0: allowed 2..=64"),
        (BuildConfig { bins: 1, ..p }, "`bins` = 1: allowed 2..=64"),
        (BuildConfig { bins: 65, ..p }, "`bins` = 65: allowed 2..=64"),
        (
            BuildConfig {
                bins: u32::MAX,
                ..p
            },
            "`bins` = 4294967295: allowed 2..=64",
        ),
        (
            BuildConfig { leaf_size: 0, ..p },
            "`leaf_size` = 0: allowed 1..=32",
        ),
        (
            BuildConfig { leaf_size: 33, ..p },
            "`leaf_size` = 33: allowed 1..=32",
        ),
        (
            BuildConfig { max_leaf: 3, ..p },
            "`max_leaf` = 3: allowed 4..=32 (at least leaf_size)",
        ),
        (
            BuildConfig {
                max_leaf: 16,
                small_below: 16,
                ..p
            },
            "`small_below` = 16: allowed 17..=512 (above max_leaf",
        ),
        (
            BuildConfig {
                small_below: 300,
                large_above: 200,
                ..p
            },
            "`large_above` = 200: allowed >= small_below (300)",
        ),
        (
            BuildConfig {
                small_below: 4,
                ..p
            },
            "`small_below` = 4: allowed 5..=512",
        ),
        (
            BuildConfig {
                small_below: 1024,
                ..p
            },
            "`small_below` = 1024",
        ),
        (
            BuildConfig {
                triangles_per_group: 0,
                ..p
            },
            "`triangles_per_group` = 0: allowed 64..=4096",
        ),
        (
            BuildConfig {
                reduction_fan_in: 1,
                ..p
            },
            "`reduction_fan_in` = 1: allowed 2..=1024",
        ),
        (BuildConfig { k_t: f32::NAN, ..p }, "`k_t` = NaN"),
        (
            BuildConfig { k_i: 0.0, ..p },
            "`k_i` = 0: allowed finite, > 0",
        ),
        (
            BuildConfig {
                k_i: f32::INFINITY,
                ..p
            },
            "`k_i` = inf",
        ),
    ]
}

#[test]
fn invalid_parameters_are_refused_by_every_builder() {
    let s = soup::random(100, 6, 1.0, 0.1);
    for (config, names) in invalid_configs() {
        let e = config.validate().unwrap_err().to_string();
        assert!(e.contains(names), "{e:?} should contain {names:?}");
        assert_eq!(refusal(&s.mesh(), &config), e);
    }
}

#[test]
fn bad_geometry_is_reported_before_bad_parameters() {
    // Both wrong: the mesh error comes first on every entry point (they all check the mesh
    // first), so users fix their input before tuning.
    let mut s = soup::random(3, 7, 1.0, 0.1);
    s.positions[0][0] = f32::NAN;
    let e = refusal(
        &s.mesh(),
        &BuildConfig {
            bins: 1,
            ..BuildConfig::paper()
        },
    );
    assert!(e.starts_with("triangle 0, vertex 0"), "{e}");
}

#[test]
fn config_strings_name_what_is_wrong() {
    for (s, names) in [
        ("bins=1", "`bins` = 1"),
        ("bins=65", "`bins` = 65"),
        ("leaf=0", "`leaf_size` = 0"),
        ("small=300,large=200", "`large_above` = 200"),
        ("bins=", "`bins`: `` is not a count"),
        ("bins=-3", "`bins`: `-3` is not a count"),
        ("bins=99999999999", "`bins`: `99999999999` is not a count"),
        ("large=5000000K", "`large`: `5000000K` is not a count"),
        ("kt=fast", "`kt`: `fast` is not a number"),
        ("kt=NaN", "`k_t` = NaN"),
        ("colour=red", "unknown key `colour`"),
        ("turbo", "unknown preset `turbo`"),
        ("bins=8=9", "`bins`: `8=9` is not a count"),
        ("bins=12", "a power of two >= 4 when refine > 0"),
        ("refine=7", "`refine` = 7"),
    ] {
        let e = BuildConfig::parse(s).unwrap_err().to_string();
        assert!(e.contains(names), "{s:?}: {e:?} should contain {names:?}");
    }
    // Odd but valid spellings still parse.
    assert_eq!(BuildConfig::parse("").unwrap(), BuildConfig::default());
    assert_eq!(
        BuildConfig::parse("refine=0").unwrap(),
        BuildConfig {
            refine: 0,
            ..BuildConfig::default()
        }
    );
    assert_eq!(
        BuildConfig::parse("refine=0,refine_from=1024,max_leaf=4,leaf=4,refine_within=0").unwrap(),
        BuildConfig::paper()
    );
    assert_eq!(
        BuildConfig::parse(" ,, fast ,").unwrap(),
        BuildConfig::fast()
    );
}

/// A gzip stream of `bytes` (flate2, which the loader reads it with).
fn gzip(bytes: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

/// Every way a scene file can be bad, with the cause its error must name after `file:`.
fn bad_files() -> Vec<(&'static str, Vec<u8>, &'static str)> {
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    let good = format!("{tri}f 1 2 3\n");
    let gz = gzip(good.repeat(200).as_bytes());
    let mut corrupt_gz = gz.clone();
    corrupt_gz[12..40].fill(0x55);
    vec![
        (
            "nan.obj",
            format!("{tri}v nan 0 0\nf 1 2 4\n").into_bytes(),
            "corner 2: vertex 4 (line 4) has a non-finite x coordinate (NaN)",
        ),
        (
            "inf.obj",
            format!("{tri}v 0 1e39 0\nf 4 2 3\n").into_bytes(),
            "vertex 4 (line 4) has a non-finite y coordinate (inf)",
        ),
        (
            "zero_index.obj",
            format!("{tri}f 1 0 3\n").into_bytes(),
            "OBJ indices start at 1",
        ),
        (
            "past_the_end.obj",
            format!("{tri}f 1 2 7\n").into_bytes(),
            "out of range",
        ),
        (
            "negative_past.obj",
            format!("{tri}f -1 -2 -9\n").into_bytes(),
            "points before the first vertex",
        ),
        (
            "two_vertices.obj",
            format!("{tri}f 1 2\n").into_bytes(),
            "at least 3 vertices",
        ),
        (
            "truncated.obj",
            format!("{tri}f 1 2 3\nv 0.5 0").into_bytes(),
            ":5:",
        ),
        (
            "not_utf8.obj",
            [tri.as_bytes(), b"# caf\xe9\nf 1 2 3\n"].concat(),
            "not UTF-8",
        ),
        ("empty.obj", Vec::new(), "no triangles"),
        ("vertices_only.obj", tri.as_bytes().to_vec(), "no triangles"),
        ("corrupt.obj.gz", corrupt_gz, "corrupt or truncated gzip"),
        (
            "truncated.obj.gz",
            gz[..gz.len() / 2].to_vec(),
            "the data ends early",
        ),
        (
            "not_gzip.obj.gz",
            good.clone().into_bytes(),
            "corrupt or truncated gzip",
        ),
    ]
}

#[test]
fn every_bad_file_is_refused_naming_file_and_cause() {
    let dir = tempfile::tempdir().unwrap();
    for (name, bytes, cause) in bad_files() {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let e = sahbvh::Scene::load(path.to_str().unwrap())
            .expect_err(name)
            .to_string();
        let file = path.display().to_string();
        assert!(
            e.starts_with(&file),
            "{name}: {e:?} should start with the file"
        );
        assert!(e.contains(cause), "{name}: {e:?} should name {cause:?}");
    }
    // A missing file, and a folder where a file should be.
    for (path, cause) in [
        (dir.path().join("missing.obj"), "cannot read"),
        (dir.path().to_path_buf(), "cannot read"),
    ] {
        let e = sahbvh::Scene::load(path.to_str().unwrap())
            .expect_err("unreadable")
            .to_string();
        assert!(
            e.starts_with(&format!("{}: {cause}", path.display())),
            "{e}"
        );
    }
}

#[test]
fn the_cli_refuses_bad_input_with_one_line_and_exit_code_1() {
    let dir = tempfile::tempdir().unwrap();
    let mut cases: Vec<(Vec<String>, String)> = Vec::new();
    for (name, bytes, cause) in bad_files() {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let p = path.display().to_string();
        cases.push((vec!["build".into(), p.clone()], cause.into()));
    }
    let folder = dir.path().display().to_string();
    let params = [
        (vec!["--bins", "1"], "`bins` = 1: allowed 2..=64"),
        (vec!["--bins", "65"], "`bins` = 65"),
        (vec!["--leaf-size", "0"], "`leaf_size` = 0"),
        (
            vec!["--config", "small=300,large=200"],
            "`large_above` = 200",
        ),
        (vec!["--config", "bins=x"], "`bins`: `x` is not a count"),
    ];
    for (args, cause) in params {
        let mut a = vec![
            "build".to_string(),
            "soup:100".into(),
            "--backend".into(),
            "cpu".into(),
        ];
        a.extend(args.iter().map(|s| s.to_string()));
        cases.push((a, cause.into()));
    }
    cases.push((vec!["build".into(), folder.clone()], "cannot read".into()));
    for (args, cause) in cases {
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = crate::cli::run(&argv);
        let err = crate::cli::stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.starts_with("error: "), "{args:?}: {err:?}");
        assert!(
            err.contains(&cause),
            "{args:?}: {err:?} should name {cause:?}"
        );
        assert_eq!(err.lines().count(), 1, "{args:?}: one line: {err:?}");
        assert!(
            crate::cli::stdout(&o).is_empty(),
            "{args:?}: nothing on stdout"
        );
    }
}
