//! Writing rendered variants to a folder with their manifest.

use crate::error::CodegenError;
use crate::render::{render_kernel, BindingInfo};
use crate::variant::VariantKey;
use serde::Serialize;

/// One file of a [`Manifest`].
#[derive(Clone, Debug, Serialize)]
pub struct ManifestEntry {
    /// File name inside the output folder.
    pub file: String,
    /// The variant.
    #[serde(flatten)]
    pub key: VariantKey,
    /// Bytes of workgroup memory the kernel declares.
    pub workgroup_memory_bytes: u32,
    /// The bindings it declares.
    pub bindings: Vec<BindingInfo>,
}

/// What [`write_variants`] wrote: `manifest.json` in the output folder.
#[derive(Clone, Debug, Serialize)]
pub struct Manifest {
    /// The generator and its version.
    pub generator: String,
    /// One entry per file.
    pub variants: Vec<ManifestEntry>,
}

/// Why [`write_variants`] failed.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// A variant did not render or validate.
    #[error(transparent)]
    Codegen(#[from] CodegenError),
    /// A file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file or folder.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Renders and validates every variant, writes each as `dir/<file_name>` and the list as
/// `dir/manifest.json` (creating `dir`). Nothing is written unless every variant validates.
pub fn write_variants(dir: &std::path::Path, keys: &[VariantKey]) -> Result<Manifest, WriteError> {
    let kernels = keys
        .iter()
        .map(render_kernel)
        .collect::<Result<Vec<_>, _>>()?;
    let io = |path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| WriteError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut variants = Vec::with_capacity(kernels.len());
    for k in kernels {
        let file = k.key.file_name();
        let path = dir.join(&file);
        std::fs::write(&path, &k.wgsl).map_err(io(&path))?;
        variants.push(ManifestEntry {
            file,
            key: k.key,
            workgroup_memory_bytes: k.workgroup_memory_bytes,
            bindings: k.bindings,
        });
    }
    let manifest = Manifest {
        generator: format!("sahbvh-codegen {}", env!("CARGO_PKG_VERSION")),
        variants,
    };
    let path = dir.join("manifest.json");
    let json = serde_json::to_string_pretty(&manifest).expect("the manifest serialises");
    std::fs::write(&path, json + "\n").map_err(io(&path))?;
    Ok(manifest)
}
