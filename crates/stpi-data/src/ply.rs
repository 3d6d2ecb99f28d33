//! Vertex positions from a binary little-endian PLY mesh, as ScanNet's `_vh_clean_2.ply` is
//! (`float x, y, z, uchar red, green, blue, alpha`, then triangle faces). Offsets come from the
//! header rather than being assumed, and faces are not read: boxes need vertices only.

use std::path::Path;

use crate::error::{DataError, Location, Result, read_file};

fn scalar_size(ty: &str) -> Option<usize> {
    Some(match ty {
        "char" | "uchar" | "int8" | "uint8" => 1,
        "short" | "ushort" | "int16" | "uint16" => 2,
        "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
        "double" | "float64" => 8,
        _ => return None,
    })
}

#[derive(Clone, Copy)]
enum Coord {
    F32(usize),
    F64(usize),
}

/// Reads the vertex positions of a binary little-endian PLY file.
pub fn read_vertices(path: &Path) -> Result<Vec<[f32; 3]>> {
    parse_vertices(path, &read_file(path)?)
}

pub fn parse_vertices(path: &Path, bytes: &[u8]) -> Result<Vec<[f32; 3]>> {
    const END: &[u8] = b"end_header\n";
    let bad = |line: usize, detail: String| malformed(path, line, detail);
    let header_len = bytes
        .windows(END.len())
        .position(|w| w == END)
        .map(|p| p + END.len())
        .ok_or_else(|| bad(1, "no `end_header` line".into()))?;
    let header = std::str::from_utf8(&bytes[..header_len])
        .map_err(|e| bad(1, format!("header is not text: {e}")))?;

    let mut lines = header.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    if lines.next().map(|(_, l)| l) != Some("ply") {
        return Err(bad(1, "the file does not start with `ply`".into()));
    }
    let mut layout = Layout {
        path,
        vertex_count: None,
        stride: 0,
        coords: [None; 3],
        in_vertex: false,
    };
    for (n, line) in lines {
        layout.line(n, line)?;
    }
    let (count, stride) = (layout.vertex_count, layout.stride);
    let count = count.ok_or_else(|| bad(1, "no `element vertex` line".into()))?;
    let [Some(x), Some(y), Some(z)] = layout.coords else {
        return Err(bad(1, "vertex element lacks x, y or z".into()));
    };
    let body = &bytes[header_len..];
    let needed = count.checked_mul(stride).filter(|&n| n <= body.len());
    if needed.is_none() {
        return Err(bad(
            1,
            format!(
                "{count} vertices of {stride} bytes need more than the {} bytes after the header",
                body.len()
            ),
        ));
    }
    let read = |v: &[u8], c: Coord| -> f32 {
        match c {
            Coord::F32(o) => f32::from_le_bytes([v[o], v[o + 1], v[o + 2], v[o + 3]]),
            Coord::F64(o) => {
                let mut b = [0u8; 8];
                b.copy_from_slice(&v[o..o + 8]);
                f64::from_le_bytes(b) as f32
            }
        }
    };
    Ok(body
        .chunks_exact(stride)
        .take(count)
        .map(|v| [read(v, x), read(v, y), read(v, z)])
        .collect())
}

fn malformed(path: &Path, line: usize, detail: String) -> DataError {
    DataError::malformed(Location::at(path).line(line), "PLY", detail)
}

fn unsupported(path: &Path, line: usize, what: String, hint: &str) -> DataError {
    DataError::Unsupported {
        at: Box::new(Location::at(path).line(line)),
        what,
        hint: hint.into(),
    }
}

/// The vertex layout as the header lines so far give it.
struct Layout<'a> {
    path: &'a Path,
    vertex_count: Option<usize>,
    /// Bytes per vertex.
    stride: usize,
    coords: [Option<Coord>; 3],
    /// Whether the properties being read are the vertices'.
    in_vertex: bool,
}

impl Layout<'_> {
    /// Takes header line `n` (after the `ply` line).
    fn line(&mut self, n: usize, line: &str) -> Result<()> {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "binary_little_endian", _] => {}
            ["format", other, _] => {
                return Err(unsupported(
                    self.path,
                    n,
                    format!("PLY format `{other}`"),
                    " (ScanNet meshes are binary_little_endian)",
                ));
            }
            ["comment", ..] | ["obj_info", ..] | ["end_header"] => {}
            ["element", "vertex", count] => {
                if self.vertex_count.is_some() {
                    return Err(malformed(self.path, n, "a second `element vertex`".into()));
                }
                let count = count.parse().map_err(|_| {
                    malformed(
                        self.path,
                        n,
                        format!("vertex count `{count}` is not a number"),
                    )
                })?;
                self.vertex_count = Some(count);
                self.in_vertex = true;
            }
            // Elements after the vertices (faces) are skipped, so their layout does not matter;
            // one before them would shift the vertex data by an amount we do not compute.
            ["element", name, _] => {
                if self.vertex_count.is_none() {
                    return Err(unsupported(
                        self.path,
                        n,
                        format!("a PLY element `{name}` before `vertex`"),
                        "",
                    ));
                }
                self.in_vertex = false;
            }
            ["property", "list", ..] if self.in_vertex => {
                return Err(unsupported(
                    self.path,
                    n,
                    "a list property on PLY vertices".into(),
                    "",
                ));
            }
            ["property", ty, name] if self.in_vertex => self.property(n, ty, name)?,
            ["property", ..] => {}
            _ => {
                return Err(malformed(
                    self.path,
                    n,
                    format!("unexpected header line `{line}`"),
                ));
            }
        }
        Ok(())
    }

    /// A scalar vertex property of type `ty`: x, y and z are found by name.
    fn property(&mut self, n: usize, ty: &str, name: &str) -> Result<()> {
        let size = scalar_size(ty)
            .ok_or_else(|| malformed(self.path, n, format!("unknown property type `{ty}`")))?;
        let axis = match name {
            "x" => Some(0),
            "y" => Some(1),
            "z" => Some(2),
            _ => None,
        };
        if let Some(axis) = axis {
            self.coords[axis] = Some(match size {
                4 if ty.starts_with("float") => Coord::F32(self.stride),
                8 => Coord::F64(self.stride),
                _ => {
                    return Err(malformed(
                        self.path,
                        n,
                        format!("vertex `{name}` is `{ty}`, expected float or double"),
                    ));
                }
            });
        }
        self.stride += size;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scannet_like(vertices: &[[f32; 3]]) -> Vec<u8> {
        let mut out = format!(
            "ply\nformat binary_little_endian 1.0\ncomment made by a test\n\
             element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
             property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n",
            vertices.len()
        )
        .into_bytes();
        for v in vertices {
            for c in v {
                out.extend_from_slice(&c.to_le_bytes());
            }
            out.extend_from_slice(&[10, 20, 30, 255]);
        }
        out.push(3);
        for i in 0..3i32 {
            out.extend_from_slice(&i.to_le_bytes());
        }
        out
    }

    #[test]
    fn reads_scannet_vertex_layout() {
        let v = [[1.0, 2.0, 3.0], [-4.0, 5.5, 6.25], [0.0, 0.0, 1e-3]];
        let got = parse_vertices(Path::new("m.ply"), &scannet_like(&v)).unwrap();
        assert_eq!(got, v);
    }

    #[test]
    fn rejects_ascii_truncation_and_missing_header() {
        let e =
            parse_vertices(Path::new("m.ply"), b"ply\nformat ascii 1.0\nend_header\n").unwrap_err();
        assert!(
            e.to_string()
                .contains("m.ply, line 2: PLY format `ascii` is not supported"),
            "{e}"
        );
        let mut bytes = scannet_like(&[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let header = bytes.len() - 2 * 16 - 13;
        bytes.truncate(header + 20);
        let e = parse_vertices(Path::new("m.ply"), &bytes).unwrap_err();
        assert!(e.to_string().contains("2 vertices of 16 bytes"), "{e}");
        let e = parse_vertices(Path::new("m.ply"), b"ply\n").unwrap_err();
        assert!(e.to_string().contains("no `end_header`"), "{e}");
    }
}
