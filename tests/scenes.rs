//! Every scene, built and checked: the shared real scenes (skipped loudly when
//! `../shared/scenes` is absent), the bundled default scene and a few procedural ones. Each
//! tree is validated and its [`tree_digest`] snapshotted with the CPU backend; the GPU tests
//! assert the same snapshots through [`assert_tree_snapshot`].

use sahbvh::{Backend, BuildConfig, Bvh, Scene};
use sahbvh_tests::{shared_scene_file, shared_scenes_or_skip, tree_digest};

/// Asserts the reviewed snapshot `tree@<name>` of a tree built with the paper's config. Any
/// backend's tree must match the CPU backend's, so every backend's test calls this. `:` and `=`
/// of spec names become `-` (snapshot files must be valid names on every OS).
pub fn assert_tree_snapshot(name: &str, bvh: &Bvh) {
    let name = name.replace([':', '='], "-");
    insta::assert_snapshot!(format!("tree@{name}"), tree_digest(bvh));
}

/// Builds `scene` on the CPU with the paper's config, validates the tree and returns it.
pub fn build_and_validate(scene: &Scene) -> Bvh {
    let config = BuildConfig::paper();
    let report = sahbvh::build(&scene.mesh(), &config, Backend::Cpu).unwrap();
    report.bvh.validate(&scene.mesh(), config.max_leaf).unwrap();
    report.bvh
}

/// A shared scene: its file under `shared/scenes`, and the counts its README publishes
/// (triangles after fan triangulation, zero-area triangles).
struct Shared {
    file: &'static str,
    triangles: usize,
    degenerate: usize,
}

fn shared_scene(name: &str, s: Shared) {
    let Some(path) = shared_scene_file(&format!("scene {name}"), s.file) else {
        return;
    };
    let scene = sahbvh::scene::load_obj_file(&path).unwrap();
    assert_eq!(scene.triangle_count(), s.triangles, "{name}: triangles");
    assert_eq!(
        scene.degenerate_triangles(),
        s.degenerate,
        "{name}: zero-area triangles"
    );
    assert_eq!(scene.material_of.len(), s.triangles);
    assert!(scene
        .material_of
        .iter()
        .all(|&m| (m as usize) < scene.materials.len()));
    // Every MTL the shared scenes name is there: nothing may fall back silently.
    assert!(scene.warnings.is_empty(), "{name}: {:?}", scene.warnings);
    let bvh = build_and_validate(&scene);
    assert_tree_snapshot(name, &bvh);
}

macro_rules! shared_scene_tests {
    ($($name:ident: $file:literal, $triangles:literal triangles, $degenerate:literal degenerate;)*) => {$(
        #[test]
        fn $name() {
            shared_scene(stringify!($name), Shared { file: $file, triangles: $triangles, degenerate: $degenerate });
        }
    )*};
}

shared_scene_tests! {
    cornell_box: "cornell-box/CornellBox-Original.obj.gz", 36 triangles, 0 degenerate;
    bunny: "bunny/bunny.obj.gz", 69_451 triangles, 0 degenerate;
    sponza: "sponza-dabrovic/sponza.obj.gz", 66_450 triangles, 6 degenerate;
    sibenik: "sibenik/sibenik.obj.gz", 75_284 triangles, 7 degenerate;
    conference: "conference/conference.obj.gz", 331_179 triangles, 0 degenerate;
    dragon: "dragon/dragon.obj.gz", 871_414 triangles, 108 degenerate;
}

#[test]
fn shared_cornell_box_is_the_bundled_box() {
    let Some(root) = shared_scenes_or_skip("shared Cornell box") else {
        return;
    };
    let shared = Scene::load(
        root.join("cornell-box/CornellBox-Original.obj.gz")
            .to_str()
            .unwrap(),
    )
    .unwrap();
    let bundled = Scene::load("default").unwrap();
    let box_positions = |s: &Scene| (0..36).map(|t| s.mesh().triangle(t)).collect::<Vec<_>>();
    assert_eq!(box_positions(&shared), box_positions(&bundled));
    assert_eq!(shared.materials, bundled.materials[..8]);
}

#[test]
fn bundled_default_scene() {
    let scene = Scene::load("default").unwrap();
    assert_eq!(
        (scene.triangle_count(), scene.degenerate_triangles()),
        (4036, 0)
    );
    assert_tree_snapshot("default", &build_and_validate(&scene));
}

#[test]
fn procedural_scenes() {
    for spec in ["sphere:20000", "soup:10000:seed=1", "terrain:16384"] {
        let scene = Scene::load(spec).unwrap();
        assert_eq!(scene.degenerate_triangles(), 0, "{spec}");
        assert_tree_snapshot(spec, &build_and_validate(&scene));
    }
}

#[test]
fn sweep_builder_validates_on_the_default_scene() {
    let scene = Scene::load("default").unwrap();
    let config = BuildConfig::paper();
    let sweep = sahbvh_cpu::sweep::build(&scene.mesh(), &config).unwrap();
    sweep.validate(&scene.mesh(), config.max_leaf).unwrap();
    let binned = build_and_validate(&scene);
    // Full sweep considers every split binning does and more, so its tree is rarely worse.
    let (s, b) = (sweep.stats(1.0, 1.0).sah, binned.stats(1.0, 1.0).sah);
    assert!(s <= b * 1.02, "sweep SAH {s} vs binned {b}");
}

#[test]
fn tree_dump_floats_read_back_bit_for_bit() {
    let scene = Scene::load("soup:3000:seed=5").unwrap();
    let bvh = build_and_validate(&scene);
    let text = serde_json::to_string(&bvh.to_json()).unwrap();
    let back: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(back["format"], "sahbvh-tree-v1");
    assert_eq!(back["triangle_count"], 3000);
    let nodes = back["nodes"].as_array().unwrap();
    assert_eq!(nodes.len(), bvh.nodes.len());
    let floats = |v: &serde_json::Value| -> Vec<u32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| (x.as_f64().unwrap() as f32).to_bits())
            .collect()
    };
    for (n, j) in bvh.nodes.iter().zip(nodes) {
        assert_eq!(floats(&j["min"]), n.min.map(f32::to_bits));
        assert_eq!(floats(&j["max"]), n.max.map(f32::to_bits));
        if n.is_leaf() {
            assert_eq!(
                (j["first"].as_u64(), j["count"].as_u64()),
                (Some(n.child_or_first as u64), Some(n.count as u64))
            );
        } else {
            assert_eq!(j["left"].as_u64(), Some(n.child_or_first as u64));
            assert_eq!(j["right"].as_u64(), Some(n.child_or_first as u64 + 1));
        }
    }
    let prims: Vec<u32> = back["prim_indices"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as u32)
        .collect();
    assert_eq!(prims, bvh.prim_indices);
}

#[test]
fn obj_file_errors_from_disk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.obj");
    std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap();
    let e = Scene::load(path.to_str().unwrap()).unwrap_err().to_string();
    assert_eq!(
        e,
        format!(
            "{}:4: vertex index 4 in `4` is out of range (the file has 3): `f 1 2 4`",
            path.display()
        )
    );
}

/// The quality bar: with the default config (two refinement rounds) the
/// binned tree's SAH cost is within 3% of the full sweep's on these scenes; the paper's config
/// alone is not on conference (12% above). Costs with K_T = K_I = 1.
fn within_three_percent_of_the_sweep(name: &str, file: &str) {
    let Some(path) = shared_scene_file(&format!("quality on {name}"), file) else {
        return;
    };
    let scene = sahbvh::scene::load_obj_file(&path).unwrap();
    let mesh = scene.mesh();
    let sah = |bvh: &Bvh| bvh.stats(1.0, 1.0).sah;
    let config = BuildConfig::default();
    let binned = sahbvh::build(&mesh, &config, Backend::Cpu).unwrap().bvh;
    binned.validate(&mesh, config.max_leaf).unwrap();
    let sweep = sahbvh_cpu::sweep::build(&mesh, &config).unwrap();
    let ratio = sah(&binned) / sah(&sweep);
    eprintln!(
        "{name}: binned {:.3}, sweep {:.3}, ratio {ratio:.4}",
        sah(&binned),
        sah(&sweep)
    );
    assert!(ratio <= 1.03, "{name}: binned/sweep SAH {ratio:.4} > 1.03");
}

#[test]
fn default_config_is_within_three_percent_of_the_sweep() {
    for (name, file) in [
        ("bunny", "bunny/bunny.obj.gz"),
        ("sponza", "sponza-dabrovic/sponza.obj.gz"),
        ("sibenik", "sibenik/sibenik.obj.gz"),
        ("conference", "conference/conference.obj.gz"),
    ] {
        within_three_percent_of_the_sweep(name, file);
    }
}
