//! Wavefront OBJ frames of an animated mesh: `frame_000000.obj`, `frame_000001.obj`, … (positions and
//! triangles, 1-based indices).

use std::fmt::Write;

use t4d_runtime::NodeError;

use crate::types::V3;

/// File name of frame `t`.
pub fn frame_name(t: usize) -> String {
    format!("frame_{t:06}.obj")
}

/// OBJ text of one frame.
pub fn obj_text(positions: &[V3], triangles: &[[u32; 3]]) -> Result<String, NodeError> {
    let n = positions.len();
    if let Some(t) = triangles
        .iter()
        .find(|t| t.iter().any(|&i| i as usize >= n))
    {
        return Err(NodeError::invalid(format!(
            "OBJ triangle {t:?} indexes past {n} vertices"
        )));
    }
    if positions.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(NodeError::invalid("OBJ frame has non-finite positions"));
    }
    let mut s = String::with_capacity(n * 32 + triangles.len() * 24);
    for p in positions {
        let _ = writeln!(s, "v {} {} {}", p.x as f32, p.y as f32, p.z as f32);
    }
    for t in triangles {
        let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    Ok(s)
}
