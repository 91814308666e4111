use super::*;
use naga::proc::Layouter;
use sahbvh_kernels::layout;
use sahbvh_kernels::rules::{self, MAX_BINS, MIN_BINS};
use sahbvh_kernels::Tier;

/// Parses WGSL that must be valid and returns its module with layouts.
fn module_of(src: &str) -> (naga::Module, Layouter) {
    let module =
        naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{}", e.emit_to_string(src)));
    let mut layouter = Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    (module, layouter)
}

fn struct_layout(
    module: &naga::Module,
    layouter: &Layouter,
    name: &str,
) -> (u32, Vec<(String, u32)>) {
    let (handle, ty) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("no struct {name}"));
    let naga::TypeInner::Struct { members, .. } = &ty.inner else {
        panic!("{name} is not a struct")
    };
    let offsets = members
        .iter()
        .map(|m| (m.name.clone().unwrap(), m.offset))
        .collect();
    (layouter[handle].size, offsets)
}

#[test]
fn interface_structs_match_rust_and_the_atomic_view_matches_node_record() {
    let src = format!(
        "{}\n{}",
        layout::wgsl_struct_declarations(),
        interface::wgsl_interface_declarations()
    );
    let (module, layouter) = module_of(&src);
    for s in layout::STRUCTS.iter().chain(interface::INTERFACE_STRUCTS) {
        let (size, _) = struct_layout(&module, &layouter, s.name);
        assert_eq!(size as usize, s.rust_size, "WGSL size of {}", s.name);
    }
    let (record_size, record) = struct_layout(&module, &layouter, "NodeRecord");
    let (atomic_size, atomic) = struct_layout(&module, &layouter, interface::NODE_RECORD_ATOMIC);
    assert_eq!(record_size, atomic_size);
    assert_eq!(record, atomic, "same fields at the same offsets");
    // The uniform's per-tier array is indexed by the position in Tier::ALL.
    // Indirect dispatch offsets are taken from the Rust struct: they must be the WGSL ones.
    let (_, dispatches) = struct_layout(&module, &layouter, "LevelDispatches");
    let rust = [
        std::mem::offset_of!(interface::LevelDispatches, level_groups),
        std::mem::offset_of!(interface::LevelDispatches, small_subtrees),
        std::mem::offset_of!(interface::LevelDispatches, plan_blocks),
    ];
    for ((name, offset), rust) in dispatches.iter().zip(rust) {
        assert_eq!(*offset as usize, rust, "LevelDispatches::{name}");
    }
    let (_, plan_stats) = struct_layout(&module, &layouter, "PlanStats");
    assert_eq!(
        plan_stats[4].1 as usize,
        std::mem::offset_of!(interface::PlanStats, next_tasks)
    );
    let (_, params) = struct_layout(&module, &layouter, "LevelParams");
    assert_eq!(params[0], ("tiers".to_string(), 0));
    assert_eq!(
        std::mem::offset_of!(interface::LevelParams, level) as u32,
        params[1].1
    );
}

#[test]
fn bin_fraction_literals_parse_to_the_host_bits() {
    for bins in MIN_BINS..=MAX_BINS {
        let fractions = rules::bin_fractions(bins);
        let src: String = fractions
            .iter()
            .enumerate()
            .map(|(k, &f)| format!("const F{k}: f32 = {};\n", f32_literal(f)))
            .collect();
        let (module, _) = module_of(&src);
        for (k, (_, c)) in module.constants.iter().enumerate() {
            let naga::Expression::Literal(naga::Literal::F32(v)) =
                module.global_expressions[c.init]
            else {
                panic!("F{k} is not an f32 literal")
            };
            assert_eq!(v.to_bits(), fractions[k].to_bits(), "bins {bins}, k {k}");
        }
    }
    assert_eq!(f32_literal(rules::pow2(-64)), "5.421011e-20f");
}

#[test]
fn rejects_bins_outside_the_range_with_the_variant_named() {
    for bins in [0, 1, 65] {
        let key = VariantKey::new(Stage::Bin, Tier::Medium, bins);
        let e = render(&key).unwrap_err();
        assert_eq!(e, CodegenError::BinsOutOfRange { key });
        assert_eq!(
            e.to_string(),
            format!("variant bin.medium.b{bins}.w256: bins = {bins} is outside 2..=64")
        );
    }
}

#[test]
fn rejects_stages_a_tier_does_not_have() {
    let e = render(&VariantKey::new(Stage::Bin, Tier::Large, 16)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "variant bin.large.b16.w256: the large tier has no `bin` stage \
         (its stages: prepare, emit, plan)"
    );
    assert!(render(&VariantKey::new(Stage::Bin, Tier::Small, 16)).is_err());
    assert!(render(&VariantKey::new(Stage::Emit, Tier::Small, 16)).is_err());
    assert!(render(&VariantKey::new(Stage::Small, Tier::Medium, 16)).is_err());
    let e = render(&VariantKey {
        workgroup_size: 100,
        ..VariantKey::new(Stage::Emit, Tier::Medium, 16)
    })
    .unwrap_err();
    assert!(matches!(e, CodegenError::WorkgroupSize { .. }), "{e}");
    // Small-kernel capacities: powers of two in range, for the small stage only.
    for bad in [0, 100, 16, 1024] {
        let key = VariantKey {
            small_capacity: bad,
            ..VariantKey::new(Stage::Small, Tier::Small, 16)
        };
        assert!(
            matches!(render(&key), Err(CodegenError::SmallCapacity { .. })),
            "{bad}"
        );
    }
    let e = render(&VariantKey {
        small_capacity: 128,
        ..VariantKey::new(Stage::SmallPlace, Tier::Small, 16)
    })
    .unwrap_err();
    assert!(matches!(e, CodegenError::SmallCapacity { .. }), "{e}");
}

#[test]
fn parse_errors_name_the_variant_and_the_line() {
    let key = VariantKey::new(Stage::Emit, Tier::Medium, 16);
    let broken = "fn main() {\n    let x = ;\n}\n";
    let e = naga::front::wgsl::parse_str(broken).unwrap_err();
    let line = e.location(broken).unwrap().line_number;
    assert_eq!(line, 2);
    // The same mapping render_kernel uses.
    let err = CodegenError::Parse {
        key,
        line,
        message: e.message().to_string(),
        diagnostic: e.emit_to_string(broken),
    };
    let text = err.to_string();
    assert!(
        text.starts_with("variant emit.medium.b16.w256: WGSL parse error at line 2:"),
        "{text}"
    );
    assert!(
        text.contains("let x = ;"),
        "the diagnostic quotes the source line: {text}"
    );
}

#[test]
fn stages_per_tier_are_data() {
    // The medium tier's level kernels run the large tier's tasks too.
    assert_eq!(
        stages_of(Tier::Large),
        vec![Stage::Prepare, Stage::Emit, Stage::Plan]
    );
    assert_eq!(level_stages(Tier::Medium), &[Stage::Bin, Stage::Partition]);
    assert_eq!(level_stages(Tier::Small), &[]);
    assert_eq!(
        stages_of(Tier::Small),
        vec![
            Stage::Prepare,
            Stage::Small,
            Stage::SmallOffsets,
            Stage::SmallPlace,
            Stage::Plan
        ]
    );
    for s in Stage::ALL {
        assert_eq!(Stage::from_name(s.name()), Some(s));
        assert!(
            Tier::ALL.iter().any(|t| stages_of(*t).contains(&s)),
            "{s} is used by some tier"
        );
    }
    assert_eq!(
        VariantKey::new(Stage::Bin, Tier::Medium, 16).file_name(),
        "bin.medium.b16.wgsl"
    );
    assert_eq!(
        VariantKey {
            workgroup_size: 64,
            ..VariantKey::new(Stage::Bin, Tier::Medium, 8)
        }
        .file_name(),
        "bin.medium.b8.w64.wgsl"
    );
    assert_eq!(
        VariantKey {
            small_capacity: 128,
            ..VariantKey::new(Stage::Small, Tier::Small, 16)
        }
        .file_name(),
        "small.small.b16.c128.wgsl"
    );
}

/// Every small capacity renders and validates, and a smaller capacity needs less workgroup
/// memory (what lets a device with little of it run the small tier).
#[test]
fn small_capacities_shrink_workgroup_memory() {
    let mut last = u32::MAX;
    for capacity in [512, 256, 128, 64, 32] {
        let key = VariantKey {
            small_capacity: capacity,
            ..VariantKey::new(Stage::Small, Tier::Small, 16)
        };
        let k = render_kernel(&key).unwrap();
        assert!(k.workgroup_memory_bytes < last, "{capacity}");
        last = k.workgroup_memory_bytes;
    }
    assert!(last <= 16 * 1024, "capacity 32 needs {last} bytes");
    // The default small_below (256) runs on devices with WebGPU's minimum of 16 KiB.
    let default = render_kernel(&VariantKey {
        small_capacity: 256,
        ..VariantKey::new(Stage::Small, Tier::Small, 16)
    })
    .unwrap();
    assert!(
        default.workgroup_memory_bytes <= 15 * 1024,
        "{} bytes",
        default.workgroup_memory_bytes
    );
}

#[test]
fn default_workgroup_size_fits_lavapipe_workgroup_memory_for_every_bin_count() {
    // lavapipe (and many desktop GPUs) offer 32 KiB; the small kernel is the largest user, in
    // the capacity the default small_below (256) needs. (With small_below = 512 it holds twice
    // the references: 64 bins then need more than 32 KiB, and such a device refuses that
    // config by name.)
    for bins in MIN_BINS..=MAX_BINS {
        for tier in Tier::ALL {
            for stage in stages_of(tier) {
                let key = VariantKey {
                    small_capacity: if stage == Stage::Small {
                        256
                    } else {
                        SMALL_CAPACITY
                    },
                    ..VariantKey::new(stage, tier, bins)
                };
                let k = render_kernel(&key).unwrap();
                assert!(
                    k.workgroup_memory_bytes <= 32 * 1024,
                    "{}: {} bytes",
                    k.key,
                    k.workgroup_memory_bytes
                );
                // WebGPU's default is 8 storage buffers per stage. The GPU planner emits a level
                // and plans the next in one pass and needs 14 (every native adapter has more;
                // the runtime checks the device's limit).
                let storage_limit = if stage == Stage::Plan { 14 } else { 8 };
                assert!(
                    k.bindings
                        .iter()
                        .filter(|b| b.access != Access::Uniform)
                        .count()
                        <= storage_limit,
                    "{}: more than {storage_limit} storage buffers",
                    k.key
                );
            }
        }
    }
}

#[test]
fn snapshots_of_the_default_variants() {
    for tier in Tier::ALL {
        for stage in stages_of(tier) {
            let key = VariantKey::new(stage, tier, 16);
            insta::assert_snapshot!(key.file_name(), render(&key).unwrap());
        }
    }
    // The refinement rounds differ from round 0 in the search before binning (`bin`), the
    // window setup, and the search's round (`partition`).
    for stage in [Stage::Bin, Stage::Partition] {
        let key = VariantKey {
            round: 1,
            ..VariantKey::new(stage, Tier::Medium, 16)
        };
        insta::assert_snapshot!(key.file_name(), render(&key).unwrap());
    }
}

/// Every refinement-round variant of every refinable bin count renders, validates, and fits
/// lavapipe's limits; rounds are refused where they do not exist.
#[test]
fn refinement_round_variants_validate() {
    for bins in [4, 8, 16, 32, 64] {
        for tier in [Tier::Medium] {
            for stage in [Stage::Bin, Stage::Partition] {
                for round in 1..=rules::MAX_REFINE {
                    let key = VariantKey {
                        round,
                        ..VariantKey::new(stage, tier, bins)
                    };
                    let k = render_kernel(&key).unwrap_or_else(|e| panic!("{e}"));
                    assert!(k.workgroup_memory_bytes <= 32 * 1024, "{key}");
                    assert!(k.bindings.len() <= 9, "{key}");
                }
            }
        }
    }
    for key in [
        VariantKey {
            round: 1,
            ..VariantKey::new(Stage::Emit, Tier::Medium, 16)
        },
        VariantKey {
            round: 1,
            ..VariantKey::new(Stage::Small, Tier::Small, 16)
        },
        VariantKey {
            round: rules::MAX_REFINE + 1,
            ..VariantKey::new(Stage::Bin, Tier::Medium, 16)
        },
        VariantKey {
            round: 1,
            ..VariantKey::new(Stage::Bin, Tier::Medium, 12)
        },
    ] {
        assert!(
            matches!(render(&key), Err(CodegenError::Round { .. })),
            "{key}"
        );
    }
    assert_eq!(
        VariantKey {
            round: 2,
            ..VariantKey::new(Stage::Partition, Tier::Medium, 16)
        }
        .file_name(),
        "partition.medium.b16.r2.wgsl"
    );
    assert_eq!(
        level_passes(1),
        vec![(Stage::Bin, 0), (Stage::Bin, 1), (Stage::Partition, 1)]
    );
    assert_eq!(
        level_passes(0),
        vec![(Stage::Bin, 0), (Stage::Partition, 0)]
    );
}

#[test]
fn task_set_size_matches_the_kernels() {
    for bins in MIN_BINS..=MAX_BINS {
        for (stage, round) in [(Stage::Bin, 0), (Stage::Partition, 0), (Stage::Emit, 0)] {
            let key = VariantKey {
                round,
                ..VariantKey::new(stage, Tier::Medium, bins)
            };
            let wgsl = render(&key).unwrap();
            // SET_WORDS = DECISION_WORD + 12, DECISION_WORD = SLOTS * 8 + 4.
            assert!(
                wgsl.contains(&format!("const SLOTS: u32 = {}u;", 3 * bins)),
                "{key}"
            );
            assert!(
                wgsl.contains("const SET_WORDS: u32 = DECISION_WORD + 12u;"),
                "{key}"
            );
            assert!(
                wgsl.contains("const DECISION_WORD: u32 = INDEX_BITS_WORD + 4u;"),
                "{key}"
            );
            assert!(
                wgsl.contains("const INDEX_BITS_WORD: u32 = SLOTS * SLOT_WORDS;"),
                "{key}"
            );
            assert!(wgsl.contains("const SLOT_WORDS: u32 = 8u;"), "{key}");
            assert_eq!(interface::task_set_size(bins), 4 * (3 * bins * 8 + 4 + 12));
            assert_eq!(interface::task_set_decision_word(bins), 3 * bins * 8 + 4);
        }
    }
}
