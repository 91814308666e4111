//! Wavefront OBJ (plain or gzip) loading through tobj, with errors that name the file and line.
//!
//! tobj parses; this module adds what a build tool needs around it:
//! - gzip and UTF-8 are checked here first, so their errors carry a line;
//! - tobj's errors carry no line, so on failure a second, diagnostic pass over the text finds
//!   the offending line (`diagnose`), at no cost to files that load;
//! - tobj splits the file into models at every `o`/`g`/`usemtl`; they are merged back into one
//!   indexed mesh in file order, and the triangle count is checked against a pre-scan of the
//!   `f` lines, since the numbering of triangles is public (tree dumps);
//! - faces with fewer than 3 vertices, which tobj would turn into degenerate triangles, are
//!   rejected with their line; polylines (`l`), which tobj would turn into triangles when they
//!   have 3 or more points, are ignored with a warning (they are not surfaces);
//! - MTL lines on which tobj 4.0 panics (`Kd` with fewer than 3 numbers) are caught first.

use super::{scene_name, Material, Scene, SceneError};
use std::borrow::Cow;
use std::cell::RefCell;
use std::io::Read;
use std::path::Path;

/// Loads an `.obj` or `.obj.gz` file (gzip is recognised by its magic bytes or a `.gz` name),
/// its MTL libraries relative to the file's folder. A missing or unreadable MTL is a warning:
/// the faces get [`Material::default_material`].
pub fn load_obj_file(path: &Path) -> Result<Scene, SceneError> {
    let file = path.display().to_string();
    let raw = std::fs::read(path).map_err(|e| {
        // `spher:100` is more likely a mistyped spec than a file name (but `C:\x.obj` is a path).
        let spec_like = file.split_once(':').is_some_and(|(head, _)| head.len() > 1 && !head.contains(['/', '\\']));
        let hint = if e.kind() == std::io::ErrorKind::NotFound && spec_like {
            " (it is not a scene spec either: those are sphere:N, soup:N[:seed=S], terrain:N[:seed=S])"
        } else {
            ""
        };
        SceneError::Io {
            file: file.clone(),
            message: format!("{e}{hint}"),
        }
    })?;
    let gz_name = path
        .extension()
        .is_some_and(|x| x.eq_ignore_ascii_case("gz"));
    let bytes = if raw.starts_with(&[0x1f, 0x8b]) || gz_name {
        gunzip(&file, &raw)?
    } else {
        raw
    };
    let text = utf8(&file, &bytes)?;
    let dir = path.parent().unwrap_or(Path::new("")).to_path_buf();
    let mut scene = load_obj_text(&file, text, |name| {
        let p = dir.join(name);
        std::fs::read(&p)
            .map(|b| (p.display().to_string(), b))
            .map_err(|e| format!("{}: {e}", p.display()))
    })?;
    scene.name = scene_name(path);
    Ok(scene)
}

/// Loads OBJ text. `file` names it in messages; `read_mtl` maps an `mtllib` name to the MTL's
/// display name and bytes (or why it cannot be read, which becomes a warning).
pub fn load_obj_text(
    file: &str,
    text: &str,
    read_mtl: impl Fn(&str) -> Result<(String, Vec<u8>), String>,
) -> Result<Scene, SceneError> {
    let joined;
    let text = match exporter_forms(text) {
        Cow::Borrowed(t) => t,
        Cow::Owned(t) => {
            joined = t;
            &joined
        }
    };
    let pre = prescan(file, text)?;
    let mut warnings = Vec::new();
    let without_polylines;
    let parsed_text = if pre.polylines > 0 {
        warn(
            &mut warnings,
            format!(
                "{file}: ignored {} polyline (`l`) elements: they are not surfaces",
                pre.polylines
            ),
        );
        without_polylines = blank_polylines(text);
        &without_polylines
    } else {
        text
    };

    let mtl_warnings = RefCell::new(Vec::new());
    let mtl_loaded = RefCell::new(false);
    let load_mtl = |p: &Path| match load_mtl(file, &p.to_string_lossy(), &read_mtl) {
        Ok(parsed) => {
            *mtl_loaded.borrow_mut() = true;
            parsed
        }
        Err(why) => {
            mtl_warnings.borrow_mut().push(why);
            Err(tobj::LoadError::OpenFileFailed)
        }
    };
    let options = tobj::LoadOptions {
        triangulate: true,
        // Points and 1- or 2-vertex faces would become degenerate triangles; the pre-scan
        // already rejected such faces, and points are not surfaces.
        ignore_points: true,
        ignore_lines: true,
        single_index: false,
    };
    let mut reader = parsed_text.as_bytes();
    // tobj has panicked on malformed input before (it still does on short MTL colours, which
    // `load_mtl` screens out); a panic must not take the caller down.
    let parsed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        tobj::load_obj_buf(&mut reader, &options, load_mtl)
    }));
    for w in mtl_warnings.into_inner() {
        warn(
            &mut warnings,
            format!("{w}; its faces get the default material"),
        );
    }
    let (models, mtl_materials) = match parsed {
        Ok(Ok((models, materials))) => (models, materials.unwrap_or_default()),
        Ok(Err(e)) => {
            let (line, message) = match diagnose(text, e) {
                Some((line, message)) => (Some(line), message),
                None => (None, format!("malformed OBJ: {e}")),
            };
            return Err(SceneError::Obj {
                file: file.to_owned(),
                line,
                message,
            });
        }
        Err(panic) => {
            let why = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            return Err(SceneError::Obj {
                file: file.to_owned(),
                line: None,
                message: format!("malformed OBJ: the OBJ parser (tobj) failed: {why}"),
            });
        }
    };

    let mut materials: Vec<Material> = mtl_materials.iter().map(Material::from_mtl).collect();
    let known = materials.len();
    let needs_default = models
        .iter()
        .any(|m| m.mesh.material_id.is_none_or(|i| i >= known));
    let default_index = materials.len() as u32;
    if needs_default {
        materials.push(Material::default_material());
    }
    let mut scene = Scene {
        name: file.to_owned(),
        materials,
        ..Default::default()
    };
    let mut defaulted = 0usize;
    for model in &models {
        let mesh = &model.mesh;
        let base = scene.positions.len() as u32;
        scene
            .positions
            .extend(mesh.positions.chunks_exact(3).map(|p| [p[0], p[1], p[2]]));
        let material = match mesh.material_id {
            Some(i) if i < known => i as u32,
            _ => default_index,
        };
        let count = mesh.indices.len() / 3;
        if material == default_index {
            defaulted += count;
        }
        scene.triangles.extend(
            mesh.indices
                .chunks_exact(3)
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
        scene
            .material_of
            .extend(std::iter::repeat_n(material, count));
    }
    if defaulted > 0 && *mtl_loaded.borrow() {
        warn(
            &mut warnings,
            format!(
                "{file}: {defaulted} {} no material of the MTL files: they get the default material",
                if defaulted == 1 { "triangle names" } else { "triangles name" }
            ),
        );
    }
    scene.warnings = warnings;

    if scene.triangles.len() as u64 != pre.triangles {
        return Err(SceneError::Obj {
            file: file.to_owned(),
            line: None,
            message: format!(
                "the OBJ parser returned {} triangles, but the file's faces make {}; refusing a numbering that may be wrong",
                scene.triangles.len(),
                pre.triangles
            ),
        });
    }
    if scene.triangles.is_empty() {
        return Err(SceneError::Empty {
            file: file.to_owned(),
        });
    }
    if let Err(e) = scene.mesh().check() {
        return Err(geometry_error(file, text, e));
    }
    Ok(scene)
}

fn warn(warnings: &mut Vec<String>, message: String) {
    log::warn!("{message}");
    warnings.push(message);
}

fn gunzip(file: &str, raw: &[u8]) -> Result<Vec<u8>, SceneError> {
    let mut out = Vec::with_capacity(raw.len() * 4);
    flate2::read::MultiGzDecoder::new(raw)
        .read_to_end(&mut out)
        .map_err(|e| SceneError::Gzip {
            file: file.to_owned(),
            message: if e.kind() == std::io::ErrorKind::UnexpectedEof {
                "the data ends early (truncated file?)".to_owned()
            } else {
                e.to_string()
            },
        })?;
    Ok(out)
}

fn utf8<'a>(file: &str, bytes: &'a [u8]) -> Result<&'a str, SceneError> {
    std::str::from_utf8(bytes).map_err(|e| {
        let good = &bytes[..e.valid_up_to()];
        let line_start = good.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        SceneError::NotUtf8 {
            file: file.to_owned(),
            line: good.iter().filter(|&&b| b == b'\n').count() + 1,
            column: good.len() - line_start + 1,
        }
    })
}

/// Reads and parses one MTL library; `Err` is the warning to give instead.
fn load_mtl(
    obj_file: &str,
    name: &str,
    read_mtl: &impl Fn(&str) -> Result<(String, Vec<u8>), String>,
) -> Result<tobj::MTLLoadResult, String> {
    let (mtl_file, bytes) =
        read_mtl(name).map_err(|why| format!("{obj_file}: material library `{name}`: {why}"))?;
    let text = std::str::from_utf8(&bytes).map_err(|e| {
        let line = bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1;
        format!("{mtl_file}:{line}: not UTF-8 text")
    })?;
    let text = &*exporter_forms(text);
    for (i, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        if let Some(key @ ("Ka" | "Kd" | "Ks" | "Ke")) = words.next() {
            if words.take(3).filter(|w| w.parse::<f32>().is_ok()).count() < 3 {
                return Err(format!(
                    "{mtl_file}:{}: `{key}` needs 3 numbers: `{}`",
                    i + 1,
                    line.trim()
                ));
            }
        }
    }
    let parsed = tobj::load_mtl_buf(&mut text.as_bytes());
    parsed
        .as_ref()
        .map_err(|e| format!("{mtl_file}: malformed MTL: {e}"))?;
    Ok(parsed)
}

struct Prescan {
    /// Triangles the `f` lines make, fan-triangulated.
    triangles: u64,
    /// `l` lines.
    polylines: usize,
}

fn prescan(file: &str, text: &str) -> Result<Prescan, SceneError> {
    let mut pre = Prescan {
        triangles: 0,
        polylines: 0,
    };
    for (i, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("f") => {
                let n = words.count();
                if n < 3 {
                    return Err(SceneError::Obj {
                        file: file.to_owned(),
                        line: Some(i + 1),
                        message: format!(
                            "a face needs at least 3 vertices, this one has {n}: `{}`",
                            excerpt(line)
                        ),
                    });
                }
                pre.triangles += n as u64 - 2;
            }
            Some("l") => pre.polylines += 1,
            _ => {}
        }
    }
    Ok(pre)
}

/// The text as tobj can read it, for two forms real exporters write that tobj does not take:
/// a leading UTF-8 byte-order mark (Windows tools; tobj would read `\u{feff}v` as an unknown
/// keyword and drop the first line) and lines continued with a trailing `\\`. A continued line
/// is joined onto its first line and an empty line is left for each joined one, so that every
/// later line keeps its number in messages.
fn exporter_forms(text: &str) -> Cow<'_, str> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    if !text.contains("\\\n") && !text.contains("\\\r\n") {
        return Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len());
    let mut pending_breaks = 0;
    for line in text.split_inclusive('\n') {
        let body = line.trim_end_matches(['\n', '\r']);
        if let Some(head) = body.strip_suffix('\\') {
            out.push_str(head);
            out.push(' ');
            pending_breaks += 1;
        } else {
            out.push_str(line);
            for _ in 0..pending_breaks {
                out.push('\n');
            }
            pending_breaks = 0;
        }
    }
    Cow::Owned(out)
}

/// The text with every `l` line emptied (line breaks kept, so line numbers stay).
fn blank_polylines(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for line in text.split_inclusive('\n') {
        if line.split_whitespace().next() == Some("l") {
            out.push_str(if line.ends_with("\r\n") {
                "\r\n"
            } else if line.ends_with('\n') {
                "\n"
            } else {
                ""
            });
        } else {
            out.push_str(line);
        }
    }
    out
}

fn excerpt(line: &str) -> String {
    let line = line.trim();
    match line.char_indices().nth(60) {
        Some((cut, _)) => format!("{}...", &line[..cut]),
        None => line.to_owned(),
    }
}

/// What tobj's error is about, so that the diagnostic pass looks for the same thing.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Problem {
    Position,
    Texcoord,
    Normal,
    FaceSyntax,
    FaceVertex,
    FaceTexcoord,
    FaceNormal,
    VertexColor,
    Material,
}

/// Finds the line tobj failed on, and says what is wrong with it.
fn diagnose(text: &str, e: tobj::LoadError) -> Option<(usize, String)> {
    use tobj::LoadError as E;
    let problem = match e {
        E::PositionParseError | E::ScalingByZeroError | E::ColorParseError => Problem::Position,
        E::TexcoordParseError => Problem::Texcoord,
        E::NormalParseError => Problem::Normal,
        E::FaceParseError | E::InvalidPolygon => Problem::FaceSyntax,
        E::FaceVertexOutOfBounds => Problem::FaceVertex,
        E::FaceTexCoordOutOfBounds => Problem::FaceTexcoord,
        E::FaceNormalOutOfBounds => Problem::FaceNormal,
        E::FaceColorOutOfBounds => Problem::VertexColor,
        E::MaterialParseError => Problem::Material,
        _ => return None,
    };
    // Totals first: tobj checks absolute indices when a model ends, against all vertices so
    // far, which for a file that loads is all of them.
    let (mut total_v, mut total_vt, mut total_vn, mut coloured) = (0i64, 0i64, 0i64, false);
    for line in text.lines() {
        let mut w = line.split_whitespace();
        match w.next() {
            Some("v") => {
                total_v += 1;
                coloured |= w.count() == 6;
            }
            Some("vt") => total_vt += 1,
            Some("vn") => total_vn += 1,
            _ => {}
        }
    }
    let (mut v, mut vt, mut vn) = (0i64, 0i64, 0i64);
    for (i, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        let Some(key) = words.next() else { continue };
        let args: Vec<&str> = words.collect();
        let numbers =
            |n: usize| args.len() >= n && args[..n].iter().all(|a| a.parse::<f32>().is_ok());
        let found = match (key, problem) {
            ("v", Problem::Position) if !numbers(3) => {
                Some("a vertex needs 3 numbers (x y z)".to_owned())
            }
            ("v", Problem::Position) => match args.len() {
                3 | 6 => None,
                4 if args[3].parse::<f32>().is_err() => {
                    Some("the weight w is not a number".to_owned())
                }
                4 if args[3].parse::<f32>() == Ok(0.0) => Some("the weight w is zero".to_owned()),
                4 => None,
                n => Some(format!(
                    "a vertex has 3 numbers, 4 (x y z w) or 6 (x y z r g b); this one has {n}"
                )),
            },
            ("v", Problem::VertexColor) if coloured && args.len() != 6 => {
                Some("this vertex has no colour, but others have (all or none must)".to_owned())
            }
            ("vt", Problem::Texcoord) if !numbers(2) => {
                Some("a texture coordinate needs 2 numbers".to_owned())
            }
            ("vn", Problem::Normal) if !numbers(3) => Some("a normal needs 3 numbers".to_owned()),
            ("usemtl", Problem::Material) if args.is_empty() => {
                Some("`usemtl` needs a material name".to_owned())
            }
            ("f", Problem::FaceSyntax) => args.iter().find_map(|a| {
                let parts: Vec<&str> = a.split('/').collect();
                let ok = parts.len() <= 3
                    && parts
                        .iter()
                        .all(|p| p.is_empty() || p.parse::<isize>().is_ok());
                (!ok).then(|| {
                    format!("`{a}` is not a face vertex (v, v/vt, v//vn or v/vt/vn, integers)")
                })
            }),
            ("f", Problem::FaceVertex | Problem::FaceTexcoord | Problem::FaceNormal) => {
                let (slot, so_far, total, what) = match problem {
                    Problem::FaceVertex => (0, v, total_v, "vertex"),
                    Problem::FaceTexcoord => (1, vt, total_vt, "texture coordinate"),
                    _ => (2, vn, total_vn, "normal"),
                };
                args.iter().find_map(|a| {
                    let part = a.split('/').nth(slot).unwrap_or("");
                    let index = match part.parse::<i64>() {
                        Ok(x) => x,
                        // A missing position is an error; a missing vt/vn is allowed.
                        Err(_) if slot == 0 => return Some(format!("`{a}` has no vertex index")),
                        Err(_) => return None,
                    };
                    match index {
                        // tobj reads a vt/vn index 0 as "none".
                        0 if slot == 0 => Some(format!("{what} index 0 in `{a}`: OBJ indices start at 1")),
                        x if x < 0 && so_far + x < 0 => Some(format!(
                            "relative {what} index {x} in `{a}` points before the first {what} ({so_far} so far)"
                        )),
                        x if x > total => Some(format!(
                            "{what} index {x} in `{a}` is out of range (the file has {total})"
                        )),
                        _ => None,
                    }
                })
            }
            _ => None,
        };
        if let Some(message) = found {
            return Some((i + 1, format!("{message}: `{}`", excerpt(line))));
        }
        match key {
            "v" => v += 1,
            "vt" => vt += 1,
            "vn" => vn += 1,
            _ => {}
        }
    }
    None
}

/// The geometry check's error (a non-finite coordinate), traced back to the face's line and the
/// vertex's line.
fn geometry_error(file: &str, text: &str, e: sahbvh_kernels::MeshError) -> SceneError {
    use sahbvh_kernels::MeshError;
    let (line, message) = match e {
        MeshError::NonFinite {
            triangle,
            corner,
            coordinate,
            value,
            ..
        } => match locate_corner(text, triangle, corner) {
            Some(at) => (
                Some(at.face_line),
                format!(
                    "triangle {triangle} (fan triangle {} of this face), corner {corner}: vertex {} (line {}) \
                     has a non-finite {coordinate} coordinate ({value})",
                    at.fan, at.vertex, at.vertex_line
                ),
            ),
            None => (None, e.to_string()),
        },
        other => (None, other.to_string()),
    };
    SceneError::Geometry {
        file: file.to_owned(),
        line,
        message,
    }
}

struct Corner {
    face_line: usize,
    fan: u64,
    vertex: i64,
    vertex_line: usize,
}

/// Face line of triangle `triangle` (in file order, fans as tobj makes them), and the OBJ vertex
/// number and `v` line behind its corner `corner`.
fn locate_corner(text: &str, triangle: u32, corner: u32) -> Option<Corner> {
    let mut first = 0u64;
    let mut v_lines = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => v_lines.push(i + 1),
            Some("f") => {
                let args: Vec<&str> = words.collect();
                let fans = args.len() as u64 - 2;
                if (triangle as u64) < first + fans {
                    let fan = triangle as u64 - first;
                    let token = args[[0, fan as usize + 1, fan as usize + 2][corner as usize % 3]];
                    let x: i64 = token.split('/').next()?.parse().ok()?;
                    let vertex = if x < 0 {
                        v_lines.len() as i64 + x + 1
                    } else {
                        x
                    };
                    // The vertex may come later in the file: keep counting `v` lines.
                    let rest = text.lines().enumerate().skip(i + 1);
                    let later = rest
                        .filter(|(_, l)| l.split_whitespace().next() == Some("v"))
                        .map(|(j, _)| j + 1);
                    let vertex_line = v_lines
                        .iter()
                        .copied()
                        .chain(later)
                        .nth(usize::try_from(vertex - 1).ok()?)?;
                    return Some(Corner {
                        face_line: i + 1,
                        fan,
                        vertex,
                        vertex_line,
                    });
                }
                first += fans;
            }
            _ => {}
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<Scene, SceneError> {
        load_obj_text("t.obj", text, |name| {
            Err(format!("no file `{name}` in this test"))
        })
    }

    fn err(text: &str) -> String {
        load(text).unwrap_err().to_string()
    }

    const QUAD: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n";

    #[test]
    fn face_order_survives_groups_materials_and_fans() {
        // tobj makes a model per g/usemtl change (5 here, one group revisited); the merged
        // triangles must still be in file order, polygons fanned from their first vertex.
        let mtl = "newmtl red\nKd 1 0 0\nnewmtl blue\nKd 0 0 1\nKs 1 1 1\nillum 3\n";
        let obj = "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\n\
                   g first\nusemtl red\nf 1 2 3 4\n\
                   g second\nusemtl blue\nf 1 2 5\n\
                   g first\nf 2 3 5\n\
                   usemtl red\nf 5 4 1 2 3\n\
                   usemtl nosuch\nf -1 -2 -3\n";
        let s = load_obj_text("t.obj", obj, |n| {
            assert_eq!(n, "m.mtl");
            Ok(("m.mtl".into(), mtl.as_bytes().to_vec()))
        })
        .unwrap();
        let v = |i: usize| {
            [
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
            ][i - 1]
        };
        let expected = [
            [1, 2, 3],
            [1, 3, 4],
            [1, 2, 5],
            [2, 3, 5],
            [5, 4, 1],
            [5, 1, 2],
            [5, 2, 3],
            [5, 4, 3],
        ];
        assert_eq!(s.triangle_count(), expected.len());
        for (t, e) in expected.iter().enumerate() {
            assert_eq!(s.mesh().triangle(t as u32), e.map(v), "triangle {t}");
        }
        let names: Vec<&str> = s
            .material_of
            .iter()
            .map(|&m| s.materials[m as usize].name.as_str())
            .collect();
        assert_eq!(
            names,
            ["red", "red", "blue", "blue", "red", "red", "red", "default"]
        );
        assert_eq!(s.materials[1].reflectivity, 1.0);
        assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
        assert!(s.warnings[0].contains("1 triangle names no material"));
    }

    #[test]
    fn missing_or_broken_mtl_is_a_warning() {
        let s = load(&format!("mtllib gone.mtl\n{QUAD}usemtl x\nf 1 2 3\n")).unwrap();
        assert_eq!(s.materials, [Material::default_material()]);
        assert_eq!(s.material_of, [0]);
        assert!(
            s.warnings[0].contains("material library `gone.mtl`: no file"),
            "{:?}",
            s.warnings
        );
        // tobj 4.0.5 panics on a colour with 2 numbers: screened, a warning naming the line.
        let s = load_obj_text(
            "t.obj",
            &format!("mtllib m.mtl\n{QUAD}usemtl a\nf 1 2 3\n"),
            |_| Ok(("m.mtl".into(), b"newmtl a\nKd 1 1\n".to_vec())),
        )
        .unwrap();
        assert!(
            s.warnings[0].starts_with("m.mtl:2: `Kd` needs 3 numbers"),
            "{:?}",
            s.warnings
        );
        assert_eq!(s.materials, [Material::default_material()]);
    }

    #[test]
    fn malformed_lines_are_named() {
        for (obj, expected) in [
            (format!("{QUAD}f 1 2\n"), "t.obj:5: a face needs at least 3 vertices, this one has 2: `f 1 2`"),
            (format!("{QUAD}f\n"), "t.obj:5: a face needs at least 3 vertices, this one has 0"),
            (format!("{QUAD}f 0 1 2\n"), "t.obj:5: vertex index 0 in `0`: OBJ indices start at 1: `f 0 1 2`"),
            (format!("{QUAD}f 1 2 5\n"), "t.obj:5: vertex index 5 in `5` is out of range (the file has 4)"),
            (format!("{QUAD}f 1 2 -5\n"), "t.obj:5: relative vertex index -5 in `-5` points before the first vertex (4 so far)"),
            (format!("v 0 0 0\nv 1 0\n{QUAD}"), "t.obj:2: a vertex needs 3 numbers (x y z): `v 1 0`"),
            (format!("v 0 0 0\nv 1 0 x\n{QUAD}"), "t.obj:2: a vertex needs 3 numbers"),
            (format!("v 0 0 0 0\n{QUAD}"), "t.obj:1: the weight w is zero"),
            (format!("v 0 0 0 1 1\n{QUAD}"), "t.obj:1: a vertex has 3 numbers, 4 (x y z w) or 6"),
            (format!("{QUAD}vt 0.5\n"), "t.obj:5: a texture coordinate needs 2 numbers"),
            (format!("{QUAD}vn 0 1\n"), "t.obj:5: a normal needs 3 numbers"),
            (format!("{QUAD}f 1 2 3/x\n"), "t.obj:5: `3/x` is not a face vertex"),
            (format!("{QUAD}f 1 2 3/1/1/1\n"), "t.obj:5: `3/1/1/1` is not a face vertex"),
            (format!("{QUAD}vt 0 0\nf 1/1 2/1 3/2\n"), "t.obj:6: texture coordinate index 2 in `3/2` is out of range (the file has 1)"),
            (format!("{QUAD}usemtl\n"), "t.obj:5: `usemtl` needs a material name"),
            ("v 0 0 0\n".to_owned(), "t.obj: the scene has no triangles"),
            (String::new(), "t.obj: the scene has no triangles"),
        ] {
            let e = err(&obj);
            assert!(e.starts_with(expected), "{obj:?}:\n got {e}\nwant {expected}");
        }
    }

    #[test]
    fn non_finite_coordinates_name_triangle_face_and_vertex() {
        let obj = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 nan 0\n# two faces\nf 1 2 3\nf 1 2 3 4\n";
        assert_eq!(
            err(obj),
            "t.obj:7: triangle 2 (fan triangle 1 of this face), corner 2: vertex 4 (line 4) has a non-finite y coordinate (NaN)"
        );
        // Overflowing text parses to infinity; relative indices resolve too.
        let obj = "v 0 0 0\nv 1 0 0\nv 1 1 1e39\nf -3 -2 -1\n";
        assert_eq!(
            err(obj),
            "t.obj:4: triangle 0 (fan triangle 0 of this face), corner 2: vertex 3 (line 3) has a non-finite z coordinate (inf)"
        );
    }

    #[test]
    fn polylines_points_and_degenerates() {
        // `l` with 3 points would be a triangle in tobj; it is ignored, the numbering of the
        // faces after it unchanged. A degenerate face is kept.
        let s = load(&format!("{QUAD}l 1 2 3\np 1\nf 1 2 3\nf 1 1 2\n")).unwrap();
        assert_eq!(s.triangle_count(), 2);
        assert_eq!(s.degenerate_triangles(), 1);
        assert!(
            s.warnings[0].contains("ignored 1 polyline"),
            "{:?}",
            s.warnings
        );
        assert_eq!(
            s.mesh().triangle(0),
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]]
        );
    }

    #[test]
    fn crlf_comments_weights_and_colours() {
        let s = load("# c\r\nv 0 0 0\r\nv 2 0 0 2\r\nv 0 1 0\r\nf 1 2 3\r\n").unwrap();
        // w divides (OBJ semantics).
        assert_eq!(
            s.mesh().triangle(0),
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        );
        // Colours are not coordinates; tobj wants them on all vertices or none.
        let s = load("v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n").unwrap();
        assert_eq!(
            s.mesh().triangle(0),
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        );
        assert_eq!(
            err("v 0 0 0 1 0 0\nv 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n"),
            "t.obj:2: this vertex has no colour, but others have (all or none must): `v 1 0 0`"
        );
    }

    #[test]
    fn forms_real_exporters_write() {
        let expect = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]];
        let tri = |text: &str| {
            let s = load(text).unwrap_or_else(|e| panic!("{e}\n{text:?}"));
            assert_eq!(s.mesh().triangle_count(), 1, "{text:?}");
            s.mesh().triangle(0)
        };
        // A UTF-8 byte-order mark (Windows exporters), alone and with CRLF line ends.
        assert_eq!(tri("\u{feff}v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n"), expect);
        assert_eq!(
            tri("\u{feff}# header\r\nv 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nf 1 2 3\r\n"),
            expect
        );
        // Tabs and runs of blanks between fields, comment lines (indented too), a blank line.
        assert_eq!(
            tri("v\t0 0\t0\n# right\nv  1   0 0\n  # top\nv 1\t1 0\n\n\tf\t1 2  3\n"),
            expect
        );
        // Negative (relative) indices and every vt/vn form.
        let with_attrs = "v 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n";
        for face in [
            "f -3 -2 -1",
            "f 1/1 2/2 3/3",
            "f 1//1 2//1 3//1",
            "f 1/1/1 2/2/1 3/3/1",
            "f -3/-3/-1 -2/-2/-1 -1/-1/-1",
        ] {
            assert_eq!(tri(&format!("{with_attrs}{face}\n")), expect, "{face}");
        }
        // A line continued with a trailing backslash; later lines keep their numbers.
        assert_eq!(
            tri("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 \\\n 2 \\\r\n3\n"),
            expect
        );
        assert_eq!(
            err("v 0 0 0\nv 1 0 \\\n0\nv 1 1 0\nf 1 2 4\n"),
            "t.obj:5: vertex index 4 in `4` is out of range (the file has 3): `f 1 2 4`"
        );
        assert_eq!(
            err("\u{feff}v 0 0 0\nv 1 0 0\nf 1 2 3\n"),
            "t.obj:3: vertex index 3 in `3` is out of range (the file has 2): `f 1 2 3`"
        );
    }

    #[test]
    fn files_gzip_and_utf8() {
        use std::io::Write;
        let dir = tempfile::tempdir().unwrap();
        let obj = format!("mtllib box.mtl\n{QUAD}usemtl a\nf 1 2 3 4\n");
        std::fs::write(
            dir.path().join("box.mtl"),
            "newmtl a\nKd 0.5 0.5 0.5\nKe 1 2 3\n",
        )
        .unwrap();
        let plain = dir.path().join("box.obj");
        std::fs::write(&plain, &obj).unwrap();
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        gz.write_all(obj.as_bytes()).unwrap();
        let gz = gz.finish().unwrap();
        let packed = dir.path().join("box.obj.gz");
        std::fs::write(&packed, &gz).unwrap();
        let a = load_obj_file(&plain).unwrap();
        let b = load_obj_file(&packed).unwrap();
        assert_eq!((a.name.as_str(), b.name.as_str()), ("box", "box"));
        assert_eq!(a.positions, b.positions);
        assert_eq!(a.materials[0].emission, [1.0, 2.0, 3.0]);
        assert!(a.warnings.is_empty() && b.warnings.is_empty());

        let show = |p: &Path| load_obj_file(p).unwrap_err().to_string();
        let truncated = dir.path().join("cut.obj.gz");
        std::fs::write(&truncated, &gz[..gz.len() - 12]).unwrap();
        assert!(show(&truncated).ends_with(
            "cut.obj.gz: corrupt or truncated gzip data: the data ends early (truncated file?)"
        ));
        let mut bad = gz.clone();
        let n = bad.len();
        bad[n - 6] ^= 0xff; // the CRC
        let corrupt = dir.path().join("crc.obj.gz");
        std::fs::write(&corrupt, &bad).unwrap();
        assert!(
            show(&corrupt).contains("crc.obj.gz: corrupt or truncated gzip data: "),
            "{}",
            show(&corrupt)
        );
        let not_gz = dir.path().join("plain.obj.gz");
        std::fs::write(&not_gz, &obj).unwrap();
        assert!(show(&not_gz).contains("plain.obj.gz: corrupt or truncated gzip data"));
        let latin1 = dir.path().join("latin1.obj");
        std::fs::write(&latin1, b"v 0 0 0\n# caf\xe9\nf 1 1 1\n").unwrap();
        assert!(show(&latin1).ends_with("latin1.obj:2: not UTF-8 text (byte 6 of the line)"));
        let missing = dir.path().join("nope.obj");
        assert!(show(&missing).contains("nope.obj: cannot read: "));
        assert!(show(Path::new("soupp:100")).contains("it is not a scene spec either"));
    }

    #[test]
    fn random_garbage_never_panics() {
        // A cheap fuzz over OBJ-like tokens: every input loads or fails with a message.
        let tokens = [
            "v", "vt", "vn", "f", "l", "p", "g", "o", "usemtl", "mtllib", "1", "-1", "0", "2/1",
            "1//1", "3/1/2", "nan", "1e40", "x", "/", "//", "-9", "4", "\n", "\n", "\n", " ", "\t",
            "\r\n", "#",
        ];
        let mut rng = sahbvh_kernels::rng::SeededRng::new(1);
        for _ in 0..3000 {
            let mut text = String::new();
            for _ in 0..40 {
                text.push_str(tokens[rng.below(tokens.len() as u32) as usize]);
                text.push(' ');
            }
            match load(&text) {
                Ok(s) => s.mesh().check().unwrap(),
                Err(e) => assert!(e.to_string().starts_with("t.obj"), "{e}"),
            }
        }
    }
}
