//! Kernel generation: every variant renders and validates, bad bin counts are refused, and the
//! manifest lists what was written.

use sahbvh_codegen::{
    render, render_kernel, stages_of, variants, write_variants, CodegenError, VariantKey,
};
use sahbvh_kernels::Tier;

#[test]
fn every_variant_renders_and_validates() {
    let keys = variants(
        &[4, 8, 16, 32, 64],
        &Tier::ALL,
        None,
        sahbvh_codegen::DEFAULT_WORKGROUP_SIZE,
    );
    // Per bin count: small: prepare, the 3 subtree stages, the planner; medium: prepare, the 2
    // level stages, emit, the planner; large: prepare, emit, the planner (the medium tier's
    // level kernels run its tasks).
    assert_eq!(keys.len(), 5 * (5 + 5 + 3));
    for key in keys {
        if let Err(e) = render_kernel(&key) {
            panic!("{e}");
        }
    }
    // The other work-group sizes, at the extreme bin counts.
    for wg in sahbvh_codegen::WORKGROUP_SIZES {
        for key in variants(&[2, 64], &Tier::ALL, None, wg) {
            if let Err(e) = render_kernel(&key) {
                panic!("{e}");
            }
        }
    }
}

#[test]
fn bins_zero_and_65_are_rejected_before_rendering() {
    for bins in [0, 65] {
        for tier in Tier::ALL {
            for stage in stages_of(tier) {
                let key = VariantKey::new(stage, tier, bins);
                match render(&key) {
                    Err(e @ CodegenError::BinsOutOfRange { .. }) => {
                        let msg = e.to_string();
                        assert!(
                            msg.contains(&key.to_string()) && msg.contains("2..=64"),
                            "{msg}"
                        );
                    }
                    other => panic!("{key}: expected BinsOutOfRange, got {other:?}"),
                }
            }
        }
    }
}

#[test]
fn write_variants_writes_files_and_manifest() {
    let dir = std::env::temp_dir().join(format!("sahbvh-codegen-test-{}", std::process::id()));
    let keys = variants(&[8, 16], &[Tier::Medium], None, 256);
    let manifest = write_variants(&dir, &keys).unwrap();
    // Per bin count: prepare, bin, partition, emit and the planner.
    assert_eq!(manifest.variants.len(), 10);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap();
    let entries = json["variants"].as_array().unwrap();
    assert_eq!(entries.len(), 10);
    for (entry, key) in entries.iter().zip(&keys) {
        let file = entry["file"].as_str().unwrap();
        assert_eq!(file, key.file_name());
        assert!(
            file.contains(&format!(".b{}", key.bins)),
            "bin count in every name: {file}"
        );
        assert_eq!(entry["stage"], key.stage.name());
        assert_eq!(entry["tier"], key.tier.name());
        assert_eq!(entry["bins"], key.bins);
        let wgsl = std::fs::read_to_string(dir.join(file)).unwrap();
        assert_eq!(wgsl, render(key).unwrap());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
