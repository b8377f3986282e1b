//! PLY point clouds: `x y z` float32 and `red green blue` uint8 per vertex, ASCII or binary
//! little-endian, written atomically; a reader for the same layout.

use std::io::Write;
use std::path::Path;

use crate::{atomic_write, IoError};

/// PLY body encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyFormat {
    /// `format binary_little_endian 1.0` (compact; what most viewers prefer).
    #[default]
    BinaryLittleEndian,
    /// `format ascii 1.0`.
    Ascii,
}

/// A colored point cloud.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// Vertex positions.
    pub points: Vec<[f32; 3]>,
    /// Vertex colors (one per point).
    pub colors: Vec<[u8; 3]>,
}

fn header(n: usize, format: PlyFormat) -> String {
    let f = match format {
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
        PlyFormat::Ascii => "ascii",
    };
    format!(
        "ply\nformat {f} 1.0\ncomment trackcraft3r\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
}

/// Encode a point cloud as PLY bytes.
pub fn encode_ply(cloud: &PointCloud, format: PlyFormat) -> Result<Vec<u8>, IoError> {
    if cloud.points.len() != cloud.colors.len() {
        return Err(IoError::BadData(format!(
            "PLY: {} points but {} colors",
            cloud.points.len(),
            cloud.colors.len()
        )));
    }
    let mut out = header(cloud.points.len(), format).into_bytes();
    for (p, c) in cloud.points.iter().zip(&cloud.colors) {
        match format {
            PlyFormat::BinaryLittleEndian => {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
                out.extend_from_slice(c);
            }
            PlyFormat::Ascii => {
                writeln!(out, "{} {} {} {} {} {}", p[0], p[1], p[2], c[0], c[1], c[2]).expect("write to a Vec");
            }
        }
    }
    Ok(out)
}

/// Write a PLY file atomically (temp file + rename).
pub fn write_ply(path: impl AsRef<Path>, cloud: &PointCloud, format: PlyFormat) -> Result<(), IoError> {
    let path = path.as_ref();
    let bytes = encode_ply(cloud, format).map_err(|e| e.in_file(path))?;
    atomic_write(path, |w| w.write_all(&bytes))
}

/// Parse PLY bytes in the layout [`encode_ply`] writes (vertex element with float `x y z`
/// and uchar `red green blue`, in that order).
pub fn decode_ply(bytes: &[u8]) -> Result<(PlyFormat, PointCloud), IoError> {
    let bad = |m: String| IoError::BadData(format!("PLY: {m}"));
    let end = b"end_header\n";
    let hend = bytes
        .windows(end.len())
        .position(|w| w == end)
        .ok_or_else(|| bad("no end_header line".into()))?
        + end.len();
    let head = std::str::from_utf8(&bytes[..hend]).map_err(|_| bad("header is not text".into()))?;
    let mut lines = head.lines();
    if lines.next() != Some("ply") {
        return Err(bad("missing the `ply` magic line".into()));
    }
    let (mut format, mut n, mut props) = (None, None, Vec::new());
    for l in lines {
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            ["format", "ascii", _] => format = Some(PlyFormat::Ascii),
            ["format", "binary_little_endian", _] => format = Some(PlyFormat::BinaryLittleEndian),
            ["format", f, _] => return Err(bad(format!("unsupported format {f}"))),
            ["element", "vertex", c] => n = Some(c.parse::<usize>().map_err(|_| bad(format!("vertex count {c}")))?),
            ["property", ty, name] => props.push(format!("{ty} {name}")),
            _ => {}
        }
    }
    let want = [
        "float x",
        "float y",
        "float z",
        "uchar red",
        "uchar green",
        "uchar blue",
    ];
    if props != want {
        return Err(bad(format!("vertex properties {props:?}, expected {want:?}")));
    }
    let format = format.ok_or_else(|| bad("no format line".into()))?;
    let n = n.ok_or_else(|| bad("no vertex element".into()))?;
    let body = &bytes[hend..];
    let mut cloud = PointCloud::default();
    match format {
        PlyFormat::BinaryLittleEndian => {
            if body.len() < n * 15 {
                return Err(IoError::Truncated(format!(
                    "PLY body: {} bytes for {n} vertices",
                    body.len()
                )));
            }
            for r in body.chunks_exact(15).take(n) {
                let f = |i: usize| f32::from_le_bytes([r[i], r[i + 1], r[i + 2], r[i + 3]]);
                cloud.points.push([f(0), f(4), f(8)]);
                cloud.colors.push([r[12], r[13], r[14]]);
            }
        }
        PlyFormat::Ascii => {
            let text = std::str::from_utf8(body).map_err(|_| bad("ASCII body is not text".into()))?;
            for (i, l) in text.lines().take(n).enumerate() {
                let w: Vec<&str> = l.split_whitespace().collect();
                if w.len() != 6 {
                    return Err(bad(format!("vertex {i}: {} values, expected 6", w.len())));
                }
                let f = |k: usize| w[k].parse::<f32>().map_err(|_| bad(format!("vertex {i}: `{}`", w[k])));
                let c = |k: usize| w[k].parse::<u8>().map_err(|_| bad(format!("vertex {i}: `{}`", w[k])));
                cloud.points.push([f(0)?, f(1)?, f(2)?]);
                cloud.colors.push([c(3)?, c(4)?, c(5)?]);
            }
            if cloud.points.len() != n {
                return Err(IoError::Truncated(format!(
                    "PLY body: {} of {n} vertices",
                    cloud.points.len()
                )));
            }
        }
    }
    Ok((format, cloud))
}

/// Read a PLY file written by [`write_ply`].
pub fn read_ply(path: impl AsRef<Path>) -> Result<(PlyFormat, PointCloud), IoError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    decode_ply(&bytes).map_err(|e| e.in_file(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_both_formats() {
        let cloud = PointCloud {
            points: vec![[0.5, -1.25, 3.0], [1e-3, 2.0, 7.5]],
            colors: vec![[255, 0, 10], [1, 2, 3]],
        };
        for f in [PlyFormat::Ascii, PlyFormat::BinaryLittleEndian] {
            let b = encode_ply(&cloud, f).unwrap();
            assert!(b.starts_with(b"ply\nformat "));
            assert_eq!(decode_ply(&b).unwrap(), (f, cloud.clone()));
        }
        let empty = encode_ply(&PointCloud::default(), PlyFormat::Ascii).unwrap();
        assert_eq!(decode_ply(&empty).unwrap().1.points.len(), 0);
    }

    #[test]
    fn bad_input_is_an_error() {
        let c = PointCloud {
            points: vec![[0.0; 3]],
            colors: vec![],
        };
        assert!(encode_ply(&c, PlyFormat::Ascii).is_err());
        assert!(decode_ply(b"ply\nformat ascii 1.0\n").is_err());
        let mut b = encode_ply(
            &PointCloud {
                points: vec![[1.0; 3]; 2],
                colors: vec![[0; 3]; 2],
            },
            PlyFormat::BinaryLittleEndian,
        )
        .unwrap();
        b.truncate(b.len() - 3);
        assert!(decode_ply(&b).is_err());
    }
}
