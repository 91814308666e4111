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
    ] {
        let e = BuildConfig::parse(s).unwrap_err().to_string();
        assert!(e.contains(names), "{s:?}: {e:?} should contain {names:?}");
    }
    // Odd but valid spellings still parse.
    assert_eq!(BuildConfig::parse("").unwrap(), BuildConfig::paper());
    assert_eq!(
        BuildConfig::parse(" ,, fast ,").unwrap(),
        BuildConfig::fast()
    );
}
