//! Camera intrinsics given as JSON text (`--intrinsics cam.json`).

use serde_json::Value;

use crate::IoError;

/// Pinhole intrinsics read from JSON: `[fx, fy, cx, cy]` in pixels, and the resolution
/// `(height, width)` they refer to when the file gives one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntrinsicsJson {
    pub k: [f64; 4],
    pub res: Option<(usize, usize)>,
}

/// Parse intrinsics JSON: `{"fx", "fy", "cx", "cy"}` (numbers, pixels) or a 3x3 matrix
/// (top level or under `"K"`, `"intrinsics"`, `"camera_matrix"`), optionally with
/// `"width"` and `"height"` (both or neither).
pub fn parse_intrinsics_json(text: &str) -> Result<IntrinsicsJson, IoError> {
    let bad = |m: String| IoError::BadIntrinsics(m);
    let v: Value = serde_json::from_str(text).map_err(|e| bad(format!("not valid JSON: {e}")))?;
    let num = |x: &Value| x.as_f64();
    let matrix = |m: &Value| -> Option<[f64; 4]> {
        let rows = m.as_array()?;
        let r: Vec<Vec<f64>> = rows
            .iter()
            .map(|r| r.as_array().map(|r| r.iter().filter_map(num).collect()))
            .collect::<Option<_>>()?;
        (r.len() == 3 && r.iter().all(|r| r.len() == 3)).then(|| [r[0][0], r[1][1], r[0][2], r[1][2]])
    };
    let k = if let Some(k) = matrix(&v) {
        k
    } else if let Some(k) = ["K", "intrinsics", "camera_matrix"]
        .iter()
        .find_map(|key| v.get(key).and_then(matrix))
    {
        k
    } else {
        let f = |key: &str| v.get(key).and_then(num);
        match (f("fx"), f("fy"), f("cx"), f("cy")) {
            (Some(fx), Some(fy), Some(cx), Some(cy)) => [fx, fy, cx, cy],
            _ => {
                return Err(bad(
                    "expected {\"fx\", \"fy\", \"cx\", \"cy\"} (numbers, pixels) or a 3x3 matrix (also under \"K\"), optionally with \"width\" and \"height\"".into(),
                ))
            }
        }
    };
    let dim = |key: &str| v.get(key).and_then(Value::as_u64).and_then(|x| usize::try_from(x).ok());
    let res = match (dim("width"), dim("height")) {
        (Some(w), Some(h)) if w > 0 && h > 0 => Some((h, w)),
        (None, None) => None,
        _ => {
            return Err(bad(
                "give both \"width\" and \"height\" (positive integers), or neither".into(),
            ))
        }
    };
    Ok(IntrinsicsJson { k, res })
}
