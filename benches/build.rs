//! Finds Embree 3 (`libembree3.so`, Debian's `libembree-dev`) and, when it is there, links it
//! and sets `cfg(embree)`; without it the benchmark builds and runs without the Embree rows.
//! `EMBREE_DIR` (with `lib/` inside) is searched first; `SAHBVH_NO_EMBREE=1` turns it off.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(embree)");
    println!("cargo::rerun-if-env-changed=EMBREE_DIR");
    println!("cargo::rerun-if-env-changed=SAHBVH_NO_EMBREE");
    if std::env::var_os("SAHBVH_NO_EMBREE").is_some_and(|v| v == "1") {
        return;
    }
    let mut dirs: Vec<std::path::PathBuf> = Vec::new();
    if let Some(d) = std::env::var_os("EMBREE_DIR") {
        dirs.push(std::path::Path::new(&d).join("lib"));
    }
    dirs.extend(
        [
            "/usr/lib/x86_64-linux-gnu",
            "/usr/lib/aarch64-linux-gnu",
            "/usr/local/lib",
            "/usr/lib64",
            "/usr/lib",
        ]
        .map(std::path::PathBuf::from),
    );
    if let Some(dir) = dirs.iter().find(|d| d.join("libembree3.so").exists()) {
        println!("cargo::rustc-link-search=native={}", dir.display());
        println!("cargo::rustc-link-lib=dylib=embree3");
        println!("cargo::rustc-cfg=embree");
    } else {
        println!("cargo::warning=libembree3.so not found: the benchmark runs without Embree (apt-get install libembree-dev)");
    }
}
