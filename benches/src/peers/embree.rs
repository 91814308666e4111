//! Embree 3 through its C API (hand-written declarations from `embree3/rtcore_builder.h`,
//! `rtcore_scene.h`, `rtcore_geometry.h`, `rtcore_ray.h` of Embree 3.13; no maintained `-sys`
//! crate covers Embree 3's `rtcBuildBVH`).
//!
//! Two uses, as Embree offers them:
//! - `rtcBuildBVH` at low (Morton), medium (binned SAH) and high (SAH with spatial splits)
//!   quality, into a binary tree whose nodes the bench allocates in Embree's thread-local
//!   allocator through callbacks, so its structure is known and its SAH computed with ours;
//!   Embree does not traverse such user trees.
//! - a scene build (`rtcCommitScene`, triangle geometry), Embree's own BVH4/8 whose structure
//!   is private: no SAH, but Embree's own traversal (`rtcIntersect1`/`rtcOccluded1`).
//!
//! Linked only when `build.rs` finds `libembree3.so` (`cfg(embree)`).

/// Why the Embree rows are missing, or `None` when Embree is linked.
pub fn missing() -> Option<&'static str> {
    if cfg!(embree) {
        None
    } else {
        Some("libembree3 was not found when the benchmark was built (apt-get install libembree-dev, then rebuild)")
    }
}

/// The Embree builders, empty without Embree.
pub fn builders() -> Vec<Box<dyn crate::builders::Builder>> {
    #[cfg(embree)]
    {
        imp::all()
    }
    #[cfg(not(embree))]
    {
        Vec::new()
    }
}

#[cfg(embree)]
#[allow(unsafe_code)] // FFI to a C library; every block states what it relies on
mod imp {
    use crate::builders::{Builder, Built, Family, FrameLoop, Tracer};
    use crate::peers::{collect_tree, PeerNode};
    use crate::rays::Ray;
    use crate::scenes::BenchScene;
    use sahbvh_kernels::{Aabb, Bvh};
    use std::any::Any;
    use std::ffi::c_void;
    use std::os::raw::c_char;
    use std::sync::OnceLock;

    type Device = *mut c_void;
    type RtcBvh = *mut c_void;
    type Alloc = *mut c_void;

    #[repr(C, align(32))]
    #[derive(Clone, Copy)]
    struct BuildPrimitive {
        lower: [f32; 3],
        geom_id: u32,
        upper: [f32; 3],
        prim_id: u32,
    }

    #[repr(C, align(16))]
    #[derive(Clone, Copy)]
    struct Bounds {
        lower: [f32; 3],
        _a0: f32,
        upper: [f32; 3],
        _a1: f32,
    }

    type CreateNode = unsafe extern "C" fn(Alloc, u32, *mut c_void) -> *mut c_void;
    type SetChildren = unsafe extern "C" fn(*mut c_void, *mut *mut c_void, u32, *mut c_void);
    type SetBounds = unsafe extern "C" fn(*mut c_void, *const *const Bounds, u32, *mut c_void);
    type CreateLeaf =
        unsafe extern "C" fn(Alloc, *const BuildPrimitive, usize, *mut c_void) -> *mut c_void;
    type SplitPrimitive = unsafe extern "C" fn(
        *const BuildPrimitive,
        u32,
        f32,
        *mut Bounds,
        *mut Bounds,
        *mut c_void,
    );

    #[repr(C)]
    struct BuildArguments {
        byte_size: usize,
        build_quality: u32,
        build_flags: u32,
        max_branching_factor: u32,
        max_depth: u32,
        sah_block_size: u32,
        min_leaf_size: u32,
        max_leaf_size: u32,
        traversal_cost: f32,
        intersection_cost: f32,
        bvh: RtcBvh,
        primitives: *mut BuildPrimitive,
        primitive_count: usize,
        primitive_array_capacity: usize,
        create_node: Option<CreateNode>,
        set_node_children: Option<SetChildren>,
        set_node_bounds: Option<SetBounds>,
        create_leaf: Option<CreateLeaf>,
        split_primitive: Option<SplitPrimitive>,
        build_progress: Option<unsafe extern "C" fn(*mut c_void, f64) -> bool>,
        user_ptr: *mut c_void,
    }

    #[repr(C, align(16))]
    #[derive(Clone, Copy)]
    struct RtcRay {
        org: [f32; 3],
        tnear: f32,
        dir: [f32; 3],
        time: f32,
        tfar: f32,
        mask: u32,
        id: u32,
        flags: u32,
    }

    #[repr(C, align(16))]
    #[derive(Clone, Copy)]
    struct RtcHit {
        ng: [f32; 3],
        u: f32,
        v: f32,
        prim_id: u32,
        geom_id: u32,
        inst_id: [u32; 1],
    }

    #[repr(C)]
    struct RtcRayHit {
        ray: RtcRay,
        hit: RtcHit,
    }

    #[repr(C)]
    struct IntersectContext {
        flags: u32,
        filter: *const c_void,
        inst_id: [u32; 1],
    }

    /// `RTCRayHit8`/`RTCRayHit16` (`rtcore_ray.h`): a ray packet and its hits, lane by lane;
    /// aligned to 64 bytes, what the 16-ray calls need (8 need 32).
    #[repr(C, align(64))]
    struct RtcRayHitN<const N: usize> {
        org: [[f32; N]; 3],
        tnear: [f32; N],
        dir: [[f32; N]; 3],
        time: [f32; N],
        tfar: [f32; N],
        mask: [u32; N],
        id: [u32; N],
        flags: [u32; N],
        ng: [[f32; N]; 3],
        u: [f32; N],
        v: [f32; N],
        prim_id: [u32; N],
        geom_id: [u32; N],
        inst_id: [[u32; N]; 1],
    }

    /// A packet's valid mask: -1 for an active ray, 0 for an inactive one.
    #[repr(C, align(64))]
    struct ValidN<const N: usize>([i32; N]);

    /// `RTC_INTERSECT_CONTEXT_FLAG_COHERENT`: the rays of a call are coherent.
    const CONTEXT_COHERENT: u32 = 1;
    /// `RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED`.
    const PROPERTY_NATIVE_RAY16: u32 = 34;

    const QUALITY_LOW: u32 = 0;
    const QUALITY_MEDIUM: u32 = 1;
    const QUALITY_HIGH: u32 = 2;
    const GEOMETRY_TRIANGLE: u32 = 0;
    const BUFFER_INDEX: u32 = 0;
    const BUFFER_VERTEX: u32 = 1;
    const FORMAT_UINT3: u32 = 0x5003;
    const FORMAT_FLOAT3: u32 = 0x9003;
    const INVALID_ID: u32 = u32::MAX;

    #[link(name = "embree3")]
    unsafe extern "C" {
        fn rtcNewDevice(config: *const c_char) -> Device;
        fn rtcGetDeviceError(device: Device) -> u32;
        fn rtcNewBVH(device: Device) -> RtcBvh;
        fn rtcBuildBVH(args: *const BuildArguments) -> *mut c_void;
        fn rtcThreadLocalAlloc(alloc: Alloc, bytes: usize, align: usize) -> *mut c_void;
        fn rtcReleaseBVH(bvh: RtcBvh);
        fn rtcNewScene(device: Device) -> *mut c_void;
        fn rtcReleaseScene(scene: *mut c_void);
        fn rtcNewGeometry(device: Device, kind: u32) -> *mut c_void;
        fn rtcSetSharedGeometryBuffer(
            geometry: *mut c_void,
            kind: u32,
            slot: u32,
            format: u32,
            ptr: *const c_void,
            byte_offset: usize,
            byte_stride: usize,
            item_count: usize,
        );
        fn rtcCommitGeometry(geometry: *mut c_void);
        fn rtcUpdateGeometryBuffer(geometry: *mut c_void, kind: u32, slot: u32);
        fn rtcAttachGeometry(scene: *mut c_void, geometry: *mut c_void) -> u32;
        fn rtcReleaseGeometry(geometry: *mut c_void);
        fn rtcCommitScene(scene: *mut c_void);
        fn rtcIntersect1(scene: *mut c_void, ctx: *mut IntersectContext, rayhit: *mut RtcRayHit);
        fn rtcOccluded1(scene: *mut c_void, ctx: *mut IntersectContext, ray: *mut RtcRay);
        // The packet calls, with untyped packet pointers so that one signature serves the four
        // (`const int* valid, RTCScene, RTCIntersectContext*, RTCRayHit8/16*` or `RTCRay8/16*`).
        fn rtcIntersect8(
            v: *const c_void,
            s: *mut c_void,
            c: *mut IntersectContext,
            r: *mut c_void,
        );
        fn rtcIntersect16(
            v: *const c_void,
            s: *mut c_void,
            c: *mut IntersectContext,
            r: *mut c_void,
        );
        fn rtcOccluded8(v: *const c_void, s: *mut c_void, c: *mut IntersectContext, r: *mut c_void);
        fn rtcOccluded16(
            v: *const c_void,
            s: *mut c_void,
            c: *mut IntersectContext,
            r: *mut c_void,
        );
        fn rtcGetDeviceProperty(device: Device, property: u32) -> isize;
    }

    /// The one device of the run (Embree's thread pool uses every core).
    struct DeviceHandle(Device);
    // SAFETY: an Embree device may be used from any thread (Embree API docs, "Thread safety").
    unsafe impl Send for DeviceHandle {}
    // SAFETY: as above.
    unsafe impl Sync for DeviceHandle {}

    fn device() -> Device {
        static DEVICE: OnceLock<DeviceHandle> = OnceLock::new();
        // SAFETY: a null config string asks for the defaults.
        DEVICE
            .get_or_init(|| DeviceHandle(unsafe { rtcNewDevice(std::ptr::null()) }))
            .0
    }

    /// A node of the tree the callbacks build: the tag tells inner from leaf.
    #[repr(C)]
    struct Inner {
        tag: u32,
        children: [*mut c_void; 2],
        bounds: [Aabb; 2],
    }

    #[repr(C)]
    struct Leaf {
        tag: u32,
        count: u32,
        /// First of `count` triangle numbers, stored right after the header.
        ids: [u32; 1],
    }

    const TAG_INNER: u32 = 0;
    const TAG_LEAF: u32 = 1;

    unsafe extern "C" fn create_node(
        alloc: Alloc,
        _children: u32,
        _user: *mut c_void,
    ) -> *mut c_void {
        // SAFETY: Embree hands a valid allocator to this callback; the memory lives until
        // rtcReleaseBVH and is written in full before it is read.
        unsafe {
            let p = rtcThreadLocalAlloc(alloc, std::mem::size_of::<Inner>(), 16) as *mut Inner;
            (*p).tag = TAG_INNER;
            (*p).children = [std::ptr::null_mut(); 2];
            (*p).bounds = [Aabb::EMPTY; 2];
            p as *mut c_void
        }
    }

    unsafe extern "C" fn set_children(
        node: *mut c_void,
        children: *mut *mut c_void,
        count: u32,
        _user: *mut c_void,
    ) {
        // SAFETY: `node` came from create_node; Embree passes `count` (2) child pointers.
        unsafe {
            let n = node as *mut Inner;
            for i in 0..count.min(2) as usize {
                (*n).children[i] = *children.add(i);
            }
        }
    }

    unsafe extern "C" fn set_bounds(
        node: *mut c_void,
        bounds: *const *const Bounds,
        count: u32,
        _user: *mut c_void,
    ) {
        // SAFETY: as in set_children, with `count` bounds pointers.
        unsafe {
            let n = node as *mut Inner;
            for i in 0..count.min(2) as usize {
                let b = &**bounds.add(i);
                (*n).bounds[i] = Aabb {
                    min: b.lower,
                    max: b.upper,
                };
            }
        }
    }

    unsafe extern "C" fn create_leaf(
        alloc: Alloc,
        prims: *const BuildPrimitive,
        count: usize,
        _user: *mut c_void,
    ) -> *mut c_void {
        // SAFETY: Embree passes `count` primitives; the leaf gets room for `count` ids after
        // its header, aligned for u32.
        unsafe {
            let bytes = std::mem::size_of::<Leaf>() + 4 * count.saturating_sub(1);
            let p = rtcThreadLocalAlloc(alloc, bytes, 16) as *mut Leaf;
            (*p).tag = TAG_LEAF;
            (*p).count = count as u32;
            let ids = std::ptr::addr_of_mut!((*p).ids) as *mut u32;
            for i in 0..count {
                *ids.add(i) = (*prims.add(i)).prim_id;
            }
            p as *mut c_void
        }
    }

    /// Splits a triangle's box at `pos` on `dim`: the boxes of the triangle's parts on each
    /// side, clipped to the primitive's current box (which earlier splits may have shrunk).
    unsafe extern "C" fn split_primitive(
        prim: *const BuildPrimitive,
        dim: u32,
        pos: f32,
        left: *mut Bounds,
        right: *mut Bounds,
        user: *mut c_void,
    ) {
        // SAFETY: `user` is the `Vec<[[f32; 3]; 3]>` of triangles passed in BuildArguments,
        // alive for the whole build; Embree passes valid primitive and output pointers.
        unsafe {
            let tris = &*(user as *const Vec<[[f32; 3]; 3]>);
            let p = &*prim;
            let v = &tris[p.prim_id as usize];
            let d = dim as usize;
            let (mut l, mut r) = (Aabb::EMPTY, Aabb::EMPTY);
            for i in 0..3 {
                let (a, b) = (v[i], v[(i + 1) % 3]);
                if a[d] <= pos {
                    l.grow_point(a);
                }
                if a[d] >= pos {
                    r.grow_point(a);
                }
                if (a[d] < pos && b[d] > pos) || (a[d] > pos && b[d] < pos) {
                    let t = (pos - a[d]) / (b[d] - a[d]);
                    let mut x: [f32; 3] = std::array::from_fn(|k| a[k] + t * (b[k] - a[k]));
                    x[d] = pos;
                    l.grow_point(x);
                    r.grow_point(x);
                }
            }
            let clip = |b: Aabb| -> Bounds {
                let lower = std::array::from_fn(|k| b.min[k].max(p.lower[k]));
                let upper = std::array::from_fn(|k| b.max[k].min(p.upper[k]));
                Bounds {
                    lower,
                    _a0: 0.0,
                    upper,
                    _a1: 0.0,
                }
            };
            *left = clip(l);
            *right = clip(r);
        }
    }

    /// `rtcBuildBVH` at one quality.
    pub struct EmbreeBuilder {
        quality: u32,
        leaf_size: u32,
    }

    /// The Embree scene build (Embree's own BVH and traversal).
    pub struct EmbreeScene;

    /// Every Embree entry of the benchmark.
    pub fn all() -> Vec<Box<dyn Builder>> {
        vec![
            Box::new(EmbreeBuilder {
                quality: QUALITY_LOW,
                leaf_size: 4,
            }),
            Box::new(EmbreeBuilder {
                quality: QUALITY_MEDIUM,
                leaf_size: 4,
            }),
            Box::new(EmbreeBuilder {
                quality: QUALITY_HIGH,
                leaf_size: 4,
            }),
            Box::new(EmbreeScene),
        ]
    }

    struct Input {
        tris: Vec<[[f32; 3]; 3]>,
    }

    struct UserTree {
        bvh: RtcBvh,
        root: *mut c_void,
        root_box: Aabb,
    }
    // SAFETY: the tree is only read after the build returned; the BVH handle is released once.
    unsafe impl Send for UserTree {}
    // SAFETY: as above: shared reads only.
    unsafe impl Sync for UserTree {}

    impl Drop for UserTree {
        fn drop(&mut self) {
            // SAFETY: the handle came from rtcNewBVH and is released exactly once.
            unsafe { rtcReleaseBVH(self.bvh) }
        }
    }

    fn quality_name(q: u32) -> &'static str {
        match q {
            QUALITY_LOW => "low",
            QUALITY_MEDIUM => "medium",
            _ => "high",
        }
    }

    fn threads() -> usize {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }

    impl Builder for EmbreeBuilder {
        fn name(&self) -> String {
            format!("embree rtcBuildBVH {}", quality_name(self.quality))
        }
        fn family(&self) -> Family {
            Family::Embree
        }
        fn threads(&self) -> usize {
            threads()
        }
        fn heap_counted(&self) -> bool {
            false
        }
        fn is_slow(&self) -> bool {
            self.quality == QUALITY_HIGH
        }
        fn prepare(&self, scene: &BenchScene) -> Box<dyn Any + Send + Sync> {
            let m = scene.mesh();
            Box::new(Input {
                tris: (0..m.triangle_count()).map(|t| m.triangle(t)).collect(),
            })
        }
        fn build(&self, input: &(dyn Any + Send + Sync)) -> Box<dyn Built> {
            let input: &Input = input
                .downcast_ref()
                .expect("prepared by EmbreeBuilder::prepare");
            let n = input.tris.len();
            // Spatial splits add references: Embree needs spare capacity in the array.
            let capacity = if self.quality == QUALITY_HIGH {
                2 * n
            } else {
                n
            };
            let mut prims: Vec<BuildPrimitive> = Vec::with_capacity(capacity);
            let mut root_box = Aabb::EMPTY;
            prims.extend(input.tris.iter().enumerate().map(|(i, v)| {
                let b = Aabb::of_triangle(v);
                root_box.merge(&b);
                BuildPrimitive {
                    lower: b.min,
                    geom_id: 0,
                    upper: b.max,
                    prim_id: i as u32,
                }
            }));
            let empty = BuildPrimitive {
                lower: [0.0; 3],
                geom_id: 0,
                upper: [0.0; 3],
                prim_id: 0,
            };
            prims.resize(capacity, empty);
            // SAFETY: the device is valid; the argument struct matches rtcore_builder.h; the
            // primitive array has `capacity` elements and the triangles outlive the build.
            unsafe {
                let bvh = rtcNewBVH(device());
                let args = BuildArguments {
                    byte_size: std::mem::size_of::<BuildArguments>(),
                    build_quality: self.quality,
                    build_flags: 0,
                    max_branching_factor: 2,
                    max_depth: 1024,
                    sah_block_size: 1,
                    min_leaf_size: 1,
                    max_leaf_size: self.leaf_size,
                    traversal_cost: 1.0,
                    intersection_cost: 1.0,
                    bvh,
                    primitives: prims.as_mut_ptr(),
                    primitive_count: n,
                    primitive_array_capacity: capacity,
                    create_node: Some(create_node),
                    set_node_children: Some(set_children),
                    set_node_bounds: Some(set_bounds),
                    create_leaf: Some(create_leaf),
                    split_primitive: Some(split_primitive),
                    build_progress: None,
                    user_ptr: &input.tris as *const Vec<[[f32; 3]; 3]> as *mut c_void,
                };
                let root = rtcBuildBVH(&args);
                let err = rtcGetDeviceError(device());
                assert!(
                    err == 0 && !root.is_null(),
                    "rtcBuildBVH failed: Embree error {err}"
                );
                Box::new(UserTree {
                    bvh,
                    root,
                    root_box,
                })
            }
        }
    }

    impl Built for UserTree {
        fn canonical(&self) -> Option<Bvh> {
            let (tree, prims) =
                collect_tree((self.root as *const c_void, self.root_box), |(p, b)| {
                    // SAFETY: every pointer in the tree came from create_node/create_leaf of this
                    // build, whose memory lives until the BVH is released in Drop.
                    unsafe {
                        if *(p as *const u32) == TAG_LEAF {
                            let l = p as *const Leaf;
                            let ids = std::ptr::addr_of!((*l).ids) as *const u32;
                            let tris =
                                std::slice::from_raw_parts(ids, (*l).count as usize).to_vec();
                            PeerNode::Leaf {
                                aabb: b,
                                triangles: tris,
                            }
                        } else {
                            let n = &*(p as *const Inner);
                            PeerNode::Inner {
                                aabb: b,
                                left: (n.children[0] as *const c_void, n.bounds[0]),
                                right: (n.children[1] as *const c_void, n.bounds[1]),
                            }
                        }
                    }
                });
            Some(Bvh::from_tree(&tree, 0, &prims))
        }
    }

    struct SceneInput {
        vertices: Vec<[f32; 4]>,
        indices: Vec<[u32; 4]>,
    }

    struct SceneTree {
        scene: *mut c_void,
    }
    // SAFETY: a committed Embree scene may be queried from many threads at once.
    unsafe impl Send for SceneTree {}
    // SAFETY: as above.
    unsafe impl Sync for SceneTree {}

    impl Drop for SceneTree {
        fn drop(&mut self) {
            // SAFETY: the scene came from rtcNewScene and is released exactly once.
            unsafe { rtcReleaseScene(self.scene) }
        }
    }

    impl Builder for EmbreeScene {
        fn name(&self) -> String {
            crate::run::EMBREE_SCENE.into()
        }
        fn family(&self) -> Family {
            Family::Embree
        }
        fn threads(&self) -> usize {
            threads()
        }
        fn heap_counted(&self) -> bool {
            false
        }
        fn prepare(&self, scene: &BenchScene) -> Box<dyn Any + Send + Sync> {
            // Stride-16 buffers: Embree may read 16 bytes at the last vertex.
            Box::new(SceneInput {
                vertices: scene
                    .positions
                    .iter()
                    .map(|p| [p[0], p[1], p[2], 0.0])
                    .collect(),
                indices: scene
                    .triangles
                    .iter()
                    .map(|t| [t[0], t[1], t[2], 0])
                    .collect(),
            })
        }
        fn build(&self, input: &(dyn Any + Send + Sync)) -> Box<dyn Built> {
            let input: &SceneInput = input
                .downcast_ref()
                .expect("prepared by EmbreeScene::prepare");
            let (scene, g) = new_scene(input);
            // SAFETY: the scene and its geometry are valid; the scene holds its own reference
            // to the geometry.
            unsafe {
                rtcReleaseGeometry(g);
                rtcCommitScene(scene.scene);
            }
            check("rtcCommitScene");
            Box::new(scene)
        }

        fn frame_loop<'a>(
            &self,
            input: &'a (dyn Any + Send + Sync),
        ) -> Option<Box<dyn FrameLoop + 'a>> {
            let input: &SceneInput = input
                .downcast_ref()
                .expect("prepared by EmbreeScene::prepare");
            let (scene, geometry) = new_scene(input);
            let mut frames = SceneFrames {
                scene,
                geometry,
                _input: input,
            };
            // The first frame's commit is the scene's first.
            frames.rebuild();
            Some(Box::new(frames))
        }
    }

    /// Panics with Embree's error code if the last call on the device failed (the bench's
    /// inputs are valid, so an error is a misuse of the API here).
    fn check(call: &str) {
        // SAFETY: the device is valid for the whole run.
        let err = unsafe { rtcGetDeviceError(device()) };
        assert!(err == 0, "{call} failed: Embree error {err}");
    }

    /// Embree's frame loop of a deforming mesh (its API manual, "rtcUpdateGeometryBuffer"):
    /// the scene and its geometry kept, the vertex buffer marked changed, the geometry and the
    /// scene committed again, which rebuilds the BVH in the memory of the last one.
    struct SceneFrames<'a> {
        scene: SceneTree,
        /// The scene's geometry (this frame loop's own reference, released on drop).
        geometry: *mut c_void,
        /// The shared buffers the geometry reads.
        _input: &'a SceneInput,
    }

    impl FrameLoop for SceneFrames<'_> {
        fn rebuild(&mut self) {
            // SAFETY: the geometry is valid (referenced until drop) and its shared buffers
            // live as long as `_input`.
            unsafe {
                rtcUpdateGeometryBuffer(self.geometry, BUFFER_VERTEX, 0);
                rtcCommitGeometry(self.geometry);
                rtcCommitScene(self.scene.scene);
            }
            check("rtcCommitScene");
        }
        fn tracer(&self) -> &dyn Tracer {
            &self.scene
        }
    }

    impl Drop for SceneFrames<'_> {
        fn drop(&mut self) {
            // SAFETY: this frame loop's reference, released once; the scene holds its own.
            unsafe { rtcReleaseGeometry(self.geometry) }
        }
    }

    /// A new scene holding one triangle geometry over `input`'s shared buffers, committed
    /// geometry, uncommitted scene; the geometry handle is returned with a reference of its own.
    fn new_scene(input: &SceneInput) -> (SceneTree, *mut c_void) {
        // SAFETY: shared buffers outlive the scene (every scene is dropped before its input:
        // see main's per-scene loop; a frame loop borrows its input).
        unsafe {
            let scene = rtcNewScene(device());
            let g = rtcNewGeometry(device(), GEOMETRY_TRIANGLE);
            rtcSetSharedGeometryBuffer(
                g,
                BUFFER_VERTEX,
                0,
                FORMAT_FLOAT3,
                input.vertices.as_ptr() as *const c_void,
                0,
                16,
                input.vertices.len(),
            );
            rtcSetSharedGeometryBuffer(
                g,
                BUFFER_INDEX,
                0,
                FORMAT_UINT3,
                input.indices.as_ptr() as *const c_void,
                0,
                16,
                input.indices.len(),
            );
            rtcCommitGeometry(g);
            rtcAttachGeometry(scene, g);
            check("rtcAttachGeometry");
            (SceneTree { scene }, g)
        }
    }

    impl Built for SceneTree {
        fn canonical(&self) -> Option<Bvh> {
            None
        }
        fn tracer<'a>(&'a self, _scene: &BenchScene) -> Option<Box<dyn Tracer + 'a>> {
            Some(Box::new(self))
        }
    }

    fn context() -> IntersectContext {
        IntersectContext {
            flags: 0,
            filter: std::ptr::null(),
            inst_id: [INVALID_ID],
        }
    }

    fn rtc_ray(r: &Ray) -> RtcRay {
        RtcRay {
            org: r.origin,
            tnear: 0.0,
            dir: r.dir,
            time: 0.0,
            tfar: r.tmax,
            mask: u32::MAX,
            id: 0,
            flags: 0,
        }
    }

    impl Tracer for SceneTree {
        fn closest(&self, r: &Ray) -> Option<f32> {
            let mut rh = RtcRayHit {
                ray: rtc_ray(r),
                hit: RtcHit {
                    ng: [0.0; 3],
                    u: 0.0,
                    v: 0.0,
                    prim_id: INVALID_ID,
                    geom_id: INVALID_ID,
                    inst_id: [INVALID_ID],
                },
            };
            let mut ctx = context();
            // SAFETY: committed scene; structs match rtcore_ray.h / rtcore_common.h.
            unsafe { rtcIntersect1(self.scene, &mut ctx, &mut rh) };
            (rh.hit.geom_id != INVALID_ID).then_some(rh.ray.tfar)
        }
        fn occluded(&self, r: &Ray) -> bool {
            let mut ray = rtc_ray(r);
            let mut ctx = context();
            // SAFETY: as above.
            unsafe { rtcOccluded1(self.scene, &mut ctx, &mut ray) };
            ray.tfar == f32::NEG_INFINITY
        }
        /// In packets (`rtcIntersect16` where the CPU has 16-wide SIMD, else `rtcIntersect8`)
        /// with the coherent-rays hint, Embree's interface for primary rays.
        fn closest_coherent(&self, rays: &[Ray]) -> usize {
            if native16() {
                rays.chunks(16).map(|c| self.packet::<16>(c, false)).sum()
            } else {
                rays.chunks(8).map(|c| self.packet::<8>(c, false)).sum()
            }
        }
        /// In packets too (`rtcOccluded16`/`8`, the coherent-rays hint).
        fn occluded_coherent(&self, rays: &[Ray]) -> usize {
            if native16() {
                rays.chunks(16).map(|c| self.packet::<16>(c, true)).sum()
            } else {
                rays.chunks(8).map(|c| self.packet::<8>(c, true)).sum()
            }
        }
    }

    /// Whether the CPU has Embree's native 16-ray packets (AVX-512); else 8 (AVX2) are native.
    fn native16() -> bool {
        static NATIVE16: OnceLock<bool> = OnceLock::new();
        // SAFETY: a valid device; the property is a plain query.
        *NATIVE16
            .get_or_init(|| unsafe { rtcGetDeviceProperty(device(), PROPERTY_NATIVE_RAY16) } > 0)
    }

    impl SceneTree {
        /// Traces up to `N` rays (8 or 16) as one packet, closest hits or (`occlusion`) any hits;
        /// returns how many hit.
        fn packet<const N: usize>(&self, rays: &[Ray], occlusion: bool) -> usize {
            debug_assert!(rays.len() <= N && (N == 8 || N == 16));
            let mut rh = RtcRayHitN::<N> {
                org: [[0.0; N]; 3],
                tnear: [0.0; N],
                dir: [[0.0; N]; 3],
                time: [0.0; N],
                tfar: [0.0; N],
                mask: [u32::MAX; N],
                id: [0; N],
                flags: [0; N],
                ng: [[0.0; N]; 3],
                u: [0.0; N],
                v: [0.0; N],
                prim_id: [INVALID_ID; N],
                geom_id: [INVALID_ID; N],
                inst_id: [[INVALID_ID; N]],
            };
            let mut valid = ValidN([0i32; N]);
            for (i, r) in rays.iter().enumerate() {
                for a in 0..3 {
                    rh.org[a][i] = r.origin[a];
                    rh.dir[a][i] = r.dir[a];
                }
                rh.tfar[i] = r.tmax;
                valid.0[i] = -1;
            }
            let mut ctx = IntersectContext {
                flags: CONTEXT_COHERENT,
                ..context()
            };
            let call: unsafe extern "C" fn(
                *const c_void,
                *mut c_void,
                *mut IntersectContext,
                *mut c_void,
            ) = match (N, occlusion) {
                (16, false) => rtcIntersect16,
                (16, true) => rtcOccluded16,
                (_, false) => rtcIntersect8,
                (_, true) => rtcOccluded8,
            };
            // SAFETY: committed scene; the packet and the mask are 64-byte aligned and laid out as
            // rtcore_ray.h's RTCRayHit8/16 (whose ray part the occlusion calls read and write);
            // N is 8 or 16 as the call picked expects.
            unsafe {
                call(
                    &valid as *const ValidN<N> as *const c_void,
                    self.scene,
                    &mut ctx,
                    &mut rh as *mut RtcRayHitN<N> as *mut c_void,
                )
            };
            if occlusion {
                return rh.tfar[..rays.len()]
                    .iter()
                    .filter(|&&t| t == f32::NEG_INFINITY)
                    .count();
            }
            rh.geom_id[..rays.len()]
                .iter()
                .filter(|&&g| g != INVALID_ID)
                .count()
        }
    }
}
