//! Whitted renders: reference images (small, checked within a tolerance), the `--hits` file,
//! renderer reuse, and dynamic scenes whose tree must be valid every frame.

use sahbvh::motion::{Animation, MotionKind};
use sahbvh::render::image::diff_rgb8;
use sahbvh::render::{
    fixtures, Camera, CameraOverrides, Lighting, RenderSettings, RenderStats, Renderer, SceneView,
};
use sahbvh::trace::{brute, read_hits, write_hits, RayTracer, Tracer};
use sahbvh::{Backend, BuildConfig, Scene};
use std::path::PathBuf;

/// Renders `scene` with the automatic camera and lights on the CPU.
fn render_cpu(scene: &Scene, width: u32, height: u32, keep_hits: bool) -> (Renderer, RenderStats) {
    let mesh = scene.mesh();
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).expect("build");
    let mut tracer = Tracer::new(Backend::Cpu, &bvh, &mesh).unwrap();
    render_with(&mut tracer, scene, width, height, keep_hits)
}

/// Renders `scene` (whose tree `tracer` holds) with the automatic camera and lights.
fn render_with(
    tracer: &mut dyn RayTracer,
    scene: &Scene,
    width: u32,
    height: u32,
    keep_hits: bool,
) -> (Renderer, RenderStats) {
    let mesh = scene.mesh();
    let view = SceneView::probe(tracer, &mesh).unwrap();
    let camera = Camera::frame(
        &view,
        width as f32 / height as f32,
        &CameraOverrides::default(),
    );
    let lighting = Lighting::for_scene(scene, &view, camera.eye);
    let mut r = Renderer::new(RenderSettings {
        width,
        height,
        keep_primary_hits: keep_hits,
        ..RenderSettings::default()
    });
    let stats = r.render(scene, tracer, &camera, &lighting).unwrap();
    (r, stats)
}

/// Compares an RGB8 image with its reviewed reference `tests/snapshots/render/<name>.png`.
///
/// Tolerance: a channel may differ by at most 8 of 255, and at most 1% of the pixels may differ
/// at all. The slack covers other platforms' `sin`/`cos`/`tan`/`powf` (libm results may differ in
/// the last bit, which moves a sphere vertex or a camera ray by an ulp and can flip a pixel at a
/// silhouette), never a shading change. `SAHBVH_BLESS=1` rewrites the reference (then look at it).
fn check_reference(name: &str, rgb8: &[u8], width: u32, height: u32) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("snapshots/render")
        .join(format!("{name}.png"));
    let write = || {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        image::RgbImage::from_raw(width, height, rgb8.to_vec())
            .unwrap()
            .save(&path)
            .unwrap();
    };
    if std::env::var_os("SAHBVH_BLESS").is_some() {
        write();
        return;
    }
    let Ok(reference) = image::open(&path) else {
        write();
        panic!(
            "no reference image {}: written now; look at it, then rerun",
            path.display()
        );
    };
    let reference = reference.into_rgb8();
    assert_eq!(
        reference.dimensions(),
        (width, height),
        "{name}: reference size"
    );
    let d = diff_rgb8(reference.as_raw(), rgb8);
    let limit = (width * height) as usize / 100;
    assert!(
        d.max_channel <= 8 && d.pixels_differing <= limit,
        "{name}: differs from {}: {d:?} (allowed: max 8 per channel, {limit} pixels)",
        path.display()
    );
}

/// The figures of a render worth reviewing in a snapshot.
#[derive(serde::Serialize)]
struct Summary {
    size: String,
    primary_rays: u64,
    shadow_rays: u64,
    total_rays: u64,
    /// Mean 8-bit value per channel.
    mean_rgb: [u32; 3],
}

fn summary(r: &Renderer, s: &RenderStats) -> Summary {
    let px = r.rgb8().len() / 3;
    let mut sum = [0u64; 3];
    for p in r.rgb8().chunks_exact(3) {
        for c in 0..3 {
            sum[c] += p[c] as u64;
        }
    }
    Summary {
        size: format!("{}x{}", r.settings().width, r.settings().height),
        primary_rays: s.primary_rays,
        shadow_rays: s.shadow_rays,
        total_rays: s.total_rays,
        mean_rgb: sum.map(|x| (x / px as u64) as u32),
    }
}

#[test]
fn cornell_box_reference_image() {
    let scene = Scene::load("default").unwrap();
    let (r, stats) = render_cpu(&scene, 64, 48, false);
    check_reference("cornell-box-64x48", r.rgb8(), 64, 48);
    insta::assert_yaml_snapshot!("cornell-box-64x48", summary(&r, &stats));
}

#[test]
fn procedural_terrain_reference_image() {
    let scene = Scene::load("terrain:8192").unwrap();
    let (r, stats) = render_cpu(&scene, 64, 48, false);
    check_reference("terrain-8192-64x48", r.rgb8(), 64, 48);
    insta::assert_yaml_snapshot!("terrain-8192-64x48", summary(&r, &stats));
}

#[test]
fn sphere_field_reference_image() {
    let scene = fixtures::sphere_field(3);
    let (r, stats) = render_cpu(&scene, 64, 48, false);
    check_reference("sphere-field-64x48", r.rgb8(), 64, 48);
    insta::assert_yaml_snapshot!("sphere-field-64x48", summary(&r, &stats));
}

/// The conference room reflects: its materials are all `illum 2`, whose
/// `Ks` is the Whitted mirror coefficient, so a render differs visibly from the same render with
/// every reflectivity set to zero.
#[test]
fn conference_render_shows_reflections() {
    let Some(path) = sahbvh_tests::shared_scene_file(
        "conference_render_shows_reflections",
        "conference/conference.obj.gz",
    ) else {
        return;
    };
    let scene = sahbvh::scene::load_obj_file(&path).unwrap();
    let reflective = scene
        .materials
        .iter()
        .filter(|m| m.reflectivity > 0.0)
        .count();
    assert!(reflective >= 30, "only {reflective} reflective materials");
    let mut matte = scene.clone();
    matte
        .materials
        .iter_mut()
        .for_each(|m| m.reflectivity = 0.0);
    let (with, _) = render_cpu(&scene, 64, 48, false);
    let (without, _) = render_cpu(&matte, 64, 48, false);
    let d = diff_rgb8(with.rgb8(), without.rgb8());
    assert!(
        d.pixels_differing * 4 > 64 * 48,
        "reflections change only {} of {} pixels",
        d.pixels_differing,
        64 * 48
    );
}

/// GPU renders: within the reference images' tolerance, and the same triangle for every camera
/// ray as the CPU render (the hits file of both backends agrees record by record).
#[test]
fn gpu_renders_match_the_cpu_renders() {
    crate::trace::with_gpu_tracer("gpu_renders_match_the_cpu_renders", |gpu, ctx| {
        for (name, scene) in [
            ("cornell-box-64x48", Scene::load("default").unwrap()),
            ("terrain-8192-64x48", Scene::load("terrain:8192").unwrap()),
            ("sphere-field-64x48", fixtures::sphere_field(3)),
        ] {
            let mesh = scene.mesh();
            let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
            gpu.set_tree(&bvh, &mesh).unwrap();
            let (g, gs) = render_with(gpu, &scene, 64, 48, true);
            let (c, cs) = render_cpu(&scene, 64, 48, true);
            check_reference(name, g.rgb8(), 64, 48);
            assert_eq!(gs.primary_rays, cs.primary_rays);
            let differing = g
                .primary_hits()
                .iter()
                .zip(c.primary_hits())
                .filter(|(a, b)| a.triangle != b.triangle)
                .count();
            assert_eq!(
                differing,
                0,
                "{name}: {differing} camera rays hit another triangle on {}",
                ctx.description()
            );
            let d = diff_rgb8(g.rgb8(), c.rgb8());
            eprintln!("{name}: GPU vs CPU image on {}: {d:?}", ctx.description());
        }
    });
}

#[test]
fn renderer_is_reusable() {
    // Same renderer, three frames (scene A, scene B, scene A): the first and last are identical.
    let a = Scene::load("default").unwrap();
    let b = fixtures::sphere_field(2);
    let settings = RenderSettings {
        width: 40,
        height: 30,
        ..RenderSettings::default()
    };
    let mut renderer = Renderer::new(settings);
    let mut frame = |s: &Scene, tracer: &mut Option<Tracer>| {
        let mesh = s.mesh();
        let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
        match tracer {
            Some(t) => t.update(&bvh, &mesh).unwrap(),
            None => *tracer = Some(Tracer::new(Backend::Cpu, &bvh, &mesh).unwrap()),
        }
        let t = tracer.as_mut().unwrap();
        let view = SceneView::probe(t, &mesh).unwrap();
        let camera = Camera::frame(&view, 4.0 / 3.0, &CameraOverrides::default());
        let lighting = Lighting::for_scene(s, &view, camera.eye);
        renderer.render(s, t, &camera, &lighting).unwrap();
        renderer.rgb8().to_vec()
    };
    let mut tracer = None;
    let first = frame(&a, &mut tracer);
    let other = frame(&b, &mut tracer);
    let again = frame(&a, &mut tracer);
    assert_eq!(first, again);
    assert_ne!(first, other);
}

#[test]
fn hits_file_holds_the_camera_rays_and_their_closest_hits() {
    let scene = Scene::load("default").unwrap();
    let (r, stats) = render_cpu(&scene, 32, 24, true);
    let records = r.primary_hits();
    assert_eq!(records.len() as u64, stats.primary_rays);
    assert_eq!(records.len(), 32 * 24);
    let mut bytes = Vec::new();
    write_hits(&mut bytes, records).unwrap();
    assert_eq!(&bytes[..8], b"SAHHITS1");
    assert_eq!(
        u32::from_le_bytes(bytes[8..12].try_into().unwrap()),
        32 * 24
    );
    assert_eq!(bytes.len(), 12 + 32 * 32 * 24);
    // Field order in a record: origin, direction, triangle, t (little-endian).
    let rec = &bytes[12..44];
    assert_eq!(
        f32::from_le_bytes(rec[0..4].try_into().unwrap()),
        records[0].origin[0]
    );
    assert_eq!(
        f32::from_le_bytes(rec[12..16].try_into().unwrap()),
        records[0].dir[0]
    );
    assert_eq!(
        u32::from_le_bytes(rec[24..28].try_into().unwrap()),
        records[0].triangle
    );
    assert_eq!(
        f32::from_le_bytes(rec[28..32].try_into().unwrap()),
        records[0].t
    );
    let back = read_hits(&bytes).unwrap();
    assert_eq!(back, records);
    let mesh = scene.mesh();
    let mut hit = 0;
    for rec in &back {
        let want = brute::closest_hit(&mesh, &sahbvh::trace::Ray::new(rec.origin, rec.dir));
        assert_eq!(
            (rec.triangle, rec.t.to_bits()),
            (want.triangle, want.t.to_bits())
        );
        hit += want.is_hit() as usize;
    }
    assert!(hit > back.len() / 2);
    // A truncated file is refused with a reason.
    assert!(read_hits(&bytes[..bytes.len() - 1])
        .unwrap_err()
        .contains("records announced"));
}

#[test]
fn animated_trees_are_valid_every_frame() {
    let config = BuildConfig::paper();
    for (scene, kind) in [
        (Scene::load("default").unwrap(), MotionKind::Wave),
        (Scene::load("default").unwrap(), MotionKind::Explode),
        (fixtures::sphere_field(2), MotionKind::Twist),
        (Scene::load("terrain:4096").unwrap(), MotionKind::Explode),
    ] {
        let mut anim = Animation::new(&scene, kind, 8);
        let mut tracer: Option<Tracer> = None;
        let mut digests = Vec::new();
        for f in 0..8 {
            let s = anim.frame(f);
            let mesh = s.mesh();
            let (bvh, _) = sahbvh_cpu::build(&mesh, &config).unwrap();
            bvh.validate(&mesh, config.max_leaf)
                .unwrap_or_else(|e| panic!("{} {kind:?} frame {f}: {e}", scene.name));
            digests.push(bvh.digest());
            match tracer.as_mut() {
                Some(t) => t.update(&bvh, &mesh).unwrap(),
                None => tracer = Some(Tracer::new(Backend::Cpu, &bvh, &mesh).unwrap()),
            }
            // The reused tracer traces this frame's geometry, not a stale one.
            let t = tracer.as_mut().unwrap();
            let b = mesh.bounds();
            let c: [f32; 3] = std::array::from_fn(|a| 0.5 * (b.min[a] + b.max[a]));
            let rays: Vec<_> = (0..64)
                .map(|i| {
                    let a = i as f32 * 0.7;
                    sahbvh::trace::Ray::new(
                        [c[0] + 3.0 * a.cos(), c[1] + 2.0, c[2] + 3.0 * a.sin()],
                        [-a.cos(), -0.6, -a.sin()],
                    )
                })
                .collect();
            let mut hits = vec![sahbvh::trace::Hit::MISS; rays.len()];
            t.closest_hits(&rays, &mut hits).unwrap();
            for (r, h) in rays.iter().zip(&hits) {
                assert_eq!(
                    h.triangle,
                    brute::closest_hit(&mesh, r).triangle,
                    "{kind:?} frame {f}"
                );
            }
        }
        // The scene really changed from frame to frame.
        digests.dedup();
        assert_eq!(
            digests.len(),
            8,
            "{} {kind:?}: some frames have the same tree",
            scene.name
        );
    }
}

#[test]
fn cli_render_writes_png_and_hits() {
    let dir = tempfile::tempdir().unwrap();
    let (png, hits) = (dir.path().join("c.png"), dir.path().join("c.hits"));
    let o = sahbvh_bin()
        .args([
            "render",
            "--backend",
            "cpu",
            "--width",
            "24",
            "--height",
            "16",
            "--out",
        ])
        .arg(&png)
        .arg("--hits")
        .arg(&hits)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for expected in [
        "scene    cornell-box (4036 triangles)",
        "build    ",
        "trace    ",
        "Mrays/s primary",
        "Mrays/s total",
    ] {
        assert!(out.contains(expected), "missing `{expected}` in\n{out}");
    }
    assert_eq!(
        image::open(&png).unwrap().into_rgb8().dimensions(),
        (24, 16)
    );
    let records = read_hits(&std::fs::read(&hits).unwrap()).unwrap();
    assert_eq!(records.len(), 24 * 16);
    // Bad arguments are refused with a message, not a panic.
    let o = sahbvh_bin()
        .args(["render", "--eye", "1,2", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected three comma-separated numbers"));
}

#[test]
fn cli_animate_prints_the_frame_table() {
    let dir = tempfile::tempdir().unwrap();
    let o = sahbvh_bin()
        .args([
            "animate",
            "--motion",
            "twist",
            "--frames",
            "3",
            "--width",
            "16",
            "--height",
            "12",
            "--backend",
            "cpu",
            "--gif",
            "--validate",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for expected in [
        "frame   build ms   trace ms   total ms      FPS",
        "median",
        "worst",
    ] {
        assert!(out.contains(expected), "missing `{expected}` in\n{out}");
    }
    for f in ["frame_0000.png", "frame_0002.png", "animation.gif"] {
        assert!(dir.path().join(f).is_file(), "{f} not written");
    }
}

#[test]
fn gpu_ray_queries_example_runs() {
    if let Err(e) = sahbvh::gpu::GpuContext::new() {
        sahbvh_tests::skip_without_gpu("gpu_ray_queries_example_runs", &e.to_string());
        return;
    }
    let mut example =
        sahbvh_tests::sahbvh_command(sahbvh_tests::Target::Example("gpu_ray_queries"));
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("q.png");
    let o = example.arg(&png).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&png).unwrap().into_rgb8();
    assert_eq!(img.dimensions(), (256, 256));
    // The back wall (lit) is in the middle of the top half; the sky colour only outside the box.
    let back_wall = img.get_pixel(128, 60).0;
    assert!(
        back_wall.iter().all(|&c| c > 150),
        "back wall {back_wall:?}"
    );
    let corner = img.get_pixel(1, 1).0;
    assert!(corner[2] > corner[0], "sky {corner:?}");
    // The binary traversal over the builder's tree as it is draws the very same image.
    let binary_png = dir.path().join("binary.png");
    let o = sahbvh_tests::sahbvh_command(sahbvh_tests::Target::Example("gpu_ray_queries"))
        .arg(&binary_png)
        .arg("binary")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("over the binary tree"));
    let binary = image::open(&binary_png).unwrap().into_rgb8();
    assert!(
        binary == img,
        "the binary and the wide traversal draw different images"
    );
}

/// The `sahbvh` binary, built once per test run.
fn sahbvh_bin() -> std::process::Command {
    sahbvh_tests::sahbvh_command(sahbvh_tests::Target::Bin("sahbvh"))
}

/// Rays leaving a huge triangle far from the origin (like the conference room's floor) must not
/// hit it again: the Wächter-Binder offset alone does not suffice there (the triangle test's
/// own error grows with the distance to the vertices), the renderer's `tmin` does.
#[test]
fn no_self_hits_from_huge_triangles() {
    use glam::Vec3;
    use sahbvh::render::whitted::{offset_ray, self_hit_tmin};
    use sahbvh::trace::{CpuTracer, Ray};
    // The conference room's floor (triangle 59 of conference.obj.gz), and a small triangle far
    // above it in the same leaf, so that the leaf's box is not flat and rays reach the floor's
    // triangle test.
    let positions: [[f32; 3]; 6] = [
        [-946.8875, -1.572159, -1016.10486],
        [-946.8875, -1.572159, 668.4894],
        [1653.2471, -1.572159, -1016.10486],
        [1500.0, 600.0, 600.0],
        [1501.0, 600.0, 600.0],
        [1500.0, 601.0, 600.0],
    ];
    let triangles = [[0u32, 1, 2], [3, 4, 5]];
    let mesh = sahbvh::TriangleMesh::new(&positions, &triangles);
    let (bvh, _) = sahbvh_cpu::build(&mesh, &BuildConfig::paper()).unwrap();
    let tracer = CpuTracer::new(&bvh, &mesh);
    let v = [positions[0], positions[1], positions[2]].map(Vec3::from);
    let n = (v[1] - v[0]).cross(v[2] - v[0]).normalize();
    let n = if n.y < 0.0 { -n } else { n };
    let (mut offset_only, mut with_tmin, mut on_floor) = (0, 0, 0);
    // The conference camera's view of its floor, and its light: hit points from camera rays.
    let (eye, light) = (
        Vec3::new(-343.6452, 258.4416, -193.58344),
        Vec3::new(-343.64517, 454.36707, -193.58344),
    );
    for i in 0..4000 {
        // Over the part of the floor in front of the camera (x -600..1000, z -1000..200).
        let target = Vec3::new(
            -600.0 + (i % 63) as f32 * 25.4,
            -1.572159,
            -1000.0 + (i / 63) as f32 * 18.75,
        );
        let hit = tracer.closest_hit(&Ray::new(eye.into(), (target - eye).normalize().into()));
        if hit.triangle != 0 {
            continue; // beyond the floor triangle's long edge
        }
        on_floor += 1;
        let p = v[0] * (1.0 - hit.u - hit.v) + v[1] * hit.u + v[2] * hit.v;
        let o = offset_ray(p, n);
        let to_light = light - o;
        let (d, dist) = (to_light.normalize(), to_light.length());
        offset_only += tracer
            .closest_hit(&Ray::segment(o.into(), d.into(), dist))
            .is_hit() as usize;
        let r = Ray {
            tmin: self_hit_tmin(p, v),
            ..Ray::segment(o.into(), d.into(), dist)
        };
        with_tmin += tracer.closest_hit(&r).is_hit() as usize;
    }
    eprintln!(
        "self hits: {offset_only} with the offset alone, {with_tmin} with the tmin, of {on_floor}"
    );
    assert!(on_floor > 2000);
    assert_eq!(with_tmin, 0, "rays leaving the triangle hit it again");
    // Why the tmin is there: the offset alone lets some of these rays hit their own triangle.
    assert!(
        offset_only > 0,
        "the offset alone sufficed here; the test no longer shows the problem"
    );
}
