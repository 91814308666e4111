//! What the fuzz targets check, as plain functions (so a stable `cargo test` can replay any
//! input, and every target stays a one-liner).
//!
//! - [`check_and_build`]: arbitrary bytes become arbitrary geometry (any float bits, NaN and
//!   infinities included; any indices) and an arbitrary config. Bad input must be refused with
//!   an error that names its cause; good input must build a valid tree. Nothing may panic.
//! - [`build_soup`]: bytes become always-valid soups built from a small palette of extreme
//!   coordinates (heavy ties, flat axes, coincident and full-range triangles) and always-valid
//!   configs that reach every tier: both builders must give valid trees over the same box.
//! - [`scene_parse`]: bytes become an OBJ file (plain or, as the loader sees them, gzip) and
//!   the MTL library `m.mtl` beside it, loaded from disk like any scene: the load fails with
//!   a message naming the file, or gives a scene every builder accepts.

use sahbvh_kernels::rules::MAX_REFINE;
use sahbvh_kernels::{BuildConfig, Bvh, TriangleMesh};

/// Reads little-endian values from the fuzzer's bytes; past the end, zeros.
struct Bytes<'a> {
    data: &'a [u8],
    at: usize,
}

impl Bytes<'_> {
    fn u8(&mut self) -> u8 {
        let b = self.data.get(self.at).copied().unwrap_or(0);
        self.at += 1;
        b
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }
    fn left(&self) -> usize {
        self.data.len().saturating_sub(self.at)
    }
}

/// Finite floats at the edges of what the rules must handle.
const SPECIAL: [f32; 24] = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.25,
    3.0,
    f32::MAX,
    -f32::MAX,
    f32::MAX / 4.0,
    -f32::MAX / 4.0,
    f32::MIN_POSITIVE,
    -f32::MIN_POSITIVE,
    4.0 * f32::MIN_POSITIVE,
    f32::from_bits(1),
    -f32::from_bits(1),
    f32::from_bits(0x007f_ffff),
    1e30,
    -1e30,
    1e-30,
    1e7,
    1e7 + 1.0,
    16_777_216.0,
    16_777_218.0,
    -16_777_216.0,
];

/// A float from raw bits, kept finite by clearing the top exponent bit when it is not.
fn finite(bits: u32) -> f32 {
    let x = f32::from_bits(bits);
    if x.is_finite() {
        x
    } else {
        f32::from_bits(bits & !0x4000_0000)
    }
}

/// Geometry and config decoded from arbitrary bytes (see [`check_and_build`]).
#[derive(Debug)]
pub struct RawInput {
    /// Vertex positions (any bits).
    pub positions: Vec<[f32; 3]>,
    /// Index triples (any values, or mostly valid ones).
    pub triangles: Vec<[u32; 3]>,
    /// Any field values.
    pub config: BuildConfig,
}

/// Layout: flags, vertex count, config fields (raw), positions, then index triples until the
/// bytes end. Flag bit 0: raw float bits (else mostly [`SPECIAL`] values); bit 1: raw `u32`
/// indices; else one byte each, `% vertices` (always in range), or with bit 2 set
/// `% (vertices + 1)` (sometimes one past the end).
pub fn decode_raw(data: &[u8]) -> RawInput {
    let mut b = Bytes { data, at: 0 };
    let flags = b.u8();
    let nv = b.u8() as usize;
    // Every field spelled out (no `..` base): a new field must be a compile error here, so
    // the fuzzer always drives all of them.
    let config = BuildConfig {
        bins: b.u8() as u32,
        leaf_size: b.u8() as u32,
        small_below: b.u16() as u32,
        large_above: b.u16() as u32,
        triangles_per_group: b.u16() as u32,
        reduction_fan_in: b.u16() as u32,
        refine: b.u8() as u32,
        refine_from: b.u16() as u32,
        k_t: f32::from_bits(b.u32()),
        k_i: f32::from_bits(b.u32()),
        max_leaf: b.u8() as u32,
        refine_within: b.u8() as u32,
    };
    let positions = (0..nv)
        .map(|_| {
            std::array::from_fn(|_| {
                if flags & 1 != 0 {
                    f32::from_bits(b.u32())
                } else {
                    let k = b.u8();
                    SPECIAL.get(k as usize).copied().unwrap_or(k as f32 - 128.0)
                }
            })
        })
        .collect();
    let per_index = if flags & 2 != 0 { 4 } else { 1 };
    let mut triangles = Vec::new();
    while b.left() >= 3 * per_index {
        triangles.push(std::array::from_fn(|_| {
            if flags & 2 != 0 {
                b.u32()
            } else if flags & 4 != 0 {
                b.u8() as u32 % (nv as u32 + 1)
            } else {
                b.u8() as u32 % (nv as u32).max(1)
            }
        }));
    }
    RawInput {
        positions,
        triangles,
        config,
    }
}

/// Arbitrary bytes through the mesh check, the config check and both builders.
pub fn check_and_build(data: &[u8]) {
    let input = decode_raw(data);
    let mesh = TriangleMesh::new(&input.positions, &input.triangles);
    let paper = BuildConfig::paper();
    if let Err(e) = mesh.check() {
        let msg = e.to_string();
        assert!(
            msg.starts_with("triangle ") || msg == "the scene has no triangles",
            "unclear mesh error: {msg}"
        );
        // Compared as text: the error holds the offending float, and NaN != NaN.
        let built = sahbvh_cpu::build(&mesh, &paper).map(|_| ());
        assert_eq!(
            built.map_err(|e| e.to_string()),
            Err(msg),
            "the builder refuses what check refuses"
        );
        return;
    }
    let config = match input.config.validate() {
        Ok(()) => input.config,
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.starts_with("invalid build parameter `"),
                "unclear config error: {msg}"
            );
            let built = sahbvh_cpu::build(&mesh, &input.config).map(|_| ());
            assert_eq!(
                built.map_err(|e| e.to_string()),
                Err(msg),
                "the builder refuses what validate refuses"
            );
            paper
        }
    };
    build_both(&mesh, &config);
}

/// Builds with both builders and checks every invariant; panics (a finding) otherwise.
fn build_both(mesh: &TriangleMesh, config: &BuildConfig) -> (Bvh, Bvh) {
    let (binned, stats) = sahbvh_cpu::build(mesh, config).expect("valid input must build");
    if let Err(e) = binned.validate(mesh, config.max_leaf) {
        panic!("binned tree invalid: {e}");
    }
    assert_eq!(stats.nodes as usize, binned.nodes.len());
    let s = binned.stats(config.k_t as f64, config.k_i as f64);
    assert!(s.sah.is_finite(), "binned SAH {}", s.sah);
    let sweep = sahbvh_cpu::sweep::build(mesh, config).expect("valid input must build");
    if let Err(e) = sweep.validate(mesh, config.max_leaf) {
        panic!("sweep tree invalid: {e}");
    }
    assert!(sweep.stats(1.0, 1.0).sah.is_finite());
    assert_eq!(
        sweep.nodes[0].aabb(),
        binned.nodes[0].aabb(),
        "same root box"
    );
    (binned, sweep)
}

/// A valid config from bytes, reaching every tier with few triangles.
fn decode_config(b: &mut Bytes) -> BuildConfig {
    let bin_pick = b.u8() as u32;
    let leaf_size = 1 + b.u8() as u32 % 32;
    // Half the inputs keep the fixed rule (max_leaf == leaf_size).
    let max_leaf = leaf_size + (b.u8() as u32 % 64).saturating_sub(32) % (33 - leaf_size);
    let tpg = [64, 128, 512, 4096][b.u8() as usize % 4];
    let small_below = max_leaf + 1 + b.u16() as u32 % (tpg.min(512) - max_leaf);
    let large_above = small_below + b.u16() as u32 % 2048;
    let reduction_fan_in = 2 + b.u8() as u32 % 15;
    let refine = b.u8() as u32 % (MAX_REFINE + 1);
    // Refinement needs a power-of-two bin count of at least 4; without it any 2..=64 is valid.
    let bins = if refine > 0 {
        4 << (bin_pick % 5)
    } else {
        2 + bin_pick % 63
    };
    // Below small_below too: the small subtrees run the rounds of their larger nodes.
    let refine_from = 1 + b.u16() as u32 % 1536;
    let refine_within = b.u8() as u32 % 17;
    let k_t = [0.0, 1.0, 0.5, 3.0][b.u8() as usize % 4];
    let k_i = [1.0, 0.25, 2.0, 1e-3][b.u8() as usize % 4];
    // Every field spelled out (no `..` base): a new field must be a compile error here.
    BuildConfig {
        bins,
        leaf_size,
        max_leaf,
        small_below,
        large_above,
        triangles_per_group: tpg,
        reduction_fan_in,
        refine,
        refine_from,
        refine_within,
        k_t,
        k_i,
    }
}

/// Always-valid soups: a per-axis palette of up to 16 values (specials or any finite bits),
/// then per vertex one palette pick per axis, until the bytes end.
pub fn build_soup(data: &[u8]) {
    let mut b = Bytes { data, at: 0 };
    let config = decode_config(&mut b);
    let palette: [Vec<f32>; 3] = std::array::from_fn(|_| {
        let n = 1 + b.u8() as usize % 16;
        (0..n)
            .map(|_| {
                let k = b.u8();
                if k < 128 {
                    SPECIAL[k as usize % SPECIAL.len()]
                } else {
                    finite(b.u32())
                }
            })
            .collect()
    });
    let mut positions = Vec::new();
    while b.left() >= 3 {
        positions.push(std::array::from_fn(|a| {
            let p = &palette[a];
            p[b.u8() as usize % p.len()]
        }));
    }
    let triangles: Vec<[u32; 3]> = (0..positions.len() as u32 / 3)
        .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
        .collect();
    let mesh = TriangleMesh::new(&positions, &triangles);
    if triangles.is_empty() {
        assert!(mesh.check().is_err());
        return;
    }
    mesh.check().expect("finite soup must pass the check");
    build_both(&mesh, &config);
}

/// The folder this process writes its scene files to (one per process: libFuzzer's `-jobs`
/// runs several).
fn scratch_dir() -> &'static std::path::Path {
    static DIR: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("sahbvh-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("fuzz scratch folder");
        d
    })
}

/// Layout: one flag byte (bit 0: write the OBJ as `s.obj.gz`, so the loader gunzips it, valid
/// or not), then the OBJ bytes, then, after the first `0xFF` byte (never in UTF-8 text), the
/// bytes of `m.mtl`.
pub fn scene_parse(data: &[u8]) {
    let Some((&flags, rest)) = data.split_first() else {
        return;
    };
    let (obj, mtl) = match rest.iter().position(|&b| b == 0xff) {
        Some(i) => (&rest[..i], &rest[i + 1..]),
        None => (rest, &[][..]),
    };
    let dir = scratch_dir();
    let path = dir.join(if flags & 1 != 0 { "s.obj.gz" } else { "s.obj" });
    std::fs::write(&path, obj).expect("write the OBJ");
    std::fs::write(dir.join("m.mtl"), mtl).expect("write the MTL");
    let loaded = sahbvh::scene::load_obj_file(&path);
    let _ = std::fs::remove_file(&path);
    let scene = match loaded {
        Ok(scene) => scene,
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.starts_with(&path.display().to_string()),
                "the error does not name the file: {msg}"
            );
            return;
        }
    };
    let mesh = scene.mesh();
    if let Err(e) = mesh.check() {
        panic!("the loader accepted a scene no builder takes: {e}");
    }
    assert_eq!(
        scene.material_of.len(),
        scene.triangles.len(),
        "one material per triangle"
    );
    assert!(
        scene
            .material_of
            .iter()
            .all(|&m| (m as usize) < scene.materials.len()),
        "material index out of range"
    );
    if scene.triangles.len() <= 4096 {
        build_both(&mesh, &BuildConfig::paper());
    }
}

/// Every kept fuzz input, per target: `regressions/<target>/<file>` beside `fuzz_targets/`.
/// Each file is an input that once crashed a target (or a seed worth keeping), replayed by the
/// tests of this crate and of the root test binary, which compiles this file as a module.
pub fn regression_inputs() -> Vec<(String, std::path::PathBuf)> {
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    // This crate's manifest is in tests/fuzz; the root test crate's in tests.
    let root = if manifest.join("fuzz_targets").is_dir() {
        manifest.join("regressions")
    } else {
        manifest.join("fuzz/regressions")
    };
    let mut inputs = Vec::new();
    for target in std::fs::read_dir(&root)
        .unwrap_or_else(|e| panic!("{}: {e}", root.display()))
        .map(|e| e.expect("regression folder entry").path())
    {
        let name = target
            .file_name()
            .and_then(|n| n.to_str())
            .expect("target folder name")
            .to_string();
        for file in std::fs::read_dir(&target).expect("target folder") {
            inputs.push((name.clone(), file.expect("regression input").path()));
        }
    }
    inputs.sort();
    inputs
}

/// Runs `data` through the target called `target`; panics on an unknown name.
pub fn run_target(target: &str, data: &[u8]) {
    match target {
        "check_and_build" => check_and_build(data),
        "build_soup" => build_soup(data),
        "scene_parse" => scene_parse(data),
        other => panic!("no fuzz target `{other}`"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regression_inputs_pass() {
        let inputs = regression_inputs();
        assert!(!inputs.is_empty(), "no regression inputs found");
        for (target, path) in inputs {
            let data = std::fs::read(&path).unwrap();
            eprintln!("replaying {target} {}", path.display());
            run_target(&target, &data);
        }
    }

    /// A stable-toolchain stand-in for the fuzzer: seeded random inputs of all lengths.
    fn random_inputs(count: usize, seed: u64) -> impl Iterator<Item = Vec<u8>> {
        let mut rng = sahbvh_kernels::rng::SeededRng::new(seed);
        (0..count).map(move |_| {
            let len = rng.below(2048) as usize;
            (0..len).map(|_| rng.next_u32() as u8).collect()
        })
    }

    #[test]
    fn random_bytes_never_panic_check_and_build() {
        for data in random_inputs(300, 1) {
            check_and_build(&data);
        }
    }

    #[test]
    fn random_bytes_never_panic_build_soup() {
        for data in random_inputs(300, 2) {
            build_soup(&data);
        }
    }

    #[test]
    fn random_bytes_never_panic_scene_parse() {
        for data in random_inputs(200, 4) {
            scene_parse(&data);
        }
        // And one that loads: OBJ text with its material library.
        let mut data = b"\0mtllib m.mtl\nusemtl red\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".to_vec();
        data.push(0xff);
        data.extend_from_slice(b"newmtl red\nKd 1 0 0\n");
        scene_parse(&data);
    }

    #[test]
    fn decoders_reach_both_outcomes() {
        // Guard against a decoder that only ever produces refused (or only accepted) input.
        let (mut refused, mut built) = (0, 0);
        for data in random_inputs(200, 3) {
            let i = decode_raw(&data);
            match TriangleMesh::new(&i.positions, &i.triangles).check() {
                Ok(()) => built += 1,
                Err(_) => refused += 1,
            }
        }
        assert!(refused > 0 && built > 0, "refused {refused}, built {built}");
    }
}
