//! Port types and the shared, content-digested values that flow along wires.
//!
//! The set of port types is closed and documented here; the geometry that each one carries is defined by the
//! node library (`t4d-nodes`), which registers a codec for every type it produces. The runtime only sees
//! `Arc<dyn Any>` plus a digest, so values are shared between nodes and never copied.

use std::any::Any;
use std::fmt;
use std::sync::Arc;

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::digest::Digest;

/// The closed set of value types a port can carry.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub enum PortType {
    /// Depth frames (metres) with camera intrinsics, optional masks and optional render ground truth.
    DepthVideo,
    /// Pinhole intrinsics (and optional extrinsics) of a depth camera.
    Camera,
    /// Fixed-topology mesh animated over frames (vertex positions per frame).
    MeshSequence,
    /// A triangle mesh.
    Mesh,
    /// One point cloud (points + normals) per frame.
    PointClouds,
    /// Embedded deformation graph over a mesh.
    DeformGraph,
    /// Tracked vertex positions per frame, with per-frame node transforms and stats.
    Trajectory,
    /// Curve skeleton: nodes, edges and the vertex partition.
    CurveSkeleton,
    /// Rooted joint tree with per-frame joint positions, bone transforms and skinning weights.
    MotionSkeleton,
    /// A skeleton embedded in a target mesh, with skinning weights.
    Rig,
    /// A rig animated over frames.
    Animation,
    /// Named numbers and series (evaluation results, stats).
    Metrics,
    /// A single number (used by tests, benchmarks and small utility nodes).
    Scalar,
    /// A record of files written by a sink node.
    Files,
}

impl PortType {
    pub const ALL: [PortType; 14] = [
        PortType::DepthVideo,
        PortType::Camera,
        PortType::MeshSequence,
        PortType::Mesh,
        PortType::PointClouds,
        PortType::DeformGraph,
        PortType::Trajectory,
        PortType::CurveSkeleton,
        PortType::MotionSkeleton,
        PortType::Rig,
        PortType::Animation,
        PortType::Metrics,
        PortType::Scalar,
        PortType::Files,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PortType::DepthVideo => "DepthVideo",
            PortType::Camera => "Camera",
            PortType::MeshSequence => "MeshSequence",
            PortType::Mesh => "Mesh",
            PortType::PointClouds => "PointClouds",
            PortType::DeformGraph => "DeformGraph",
            PortType::Trajectory => "Trajectory",
            PortType::CurveSkeleton => "CurveSkeleton",
            PortType::MotionSkeleton => "MotionSkeleton",
            PortType::Rig => "Rig",
            PortType::Animation => "Animation",
            PortType::Metrics => "Metrics",
            PortType::Scalar => "Scalar",
            PortType::Files => "Files",
        }
    }

    /// A stable RGB colour for pins and wires in the editor.
    pub fn color(self) -> [u8; 3] {
        let i = PortType::ALL.iter().position(|p| *p == self).unwrap_or(0) as f32;
        let h = (i * 0.618_034).fract();
        hsv_to_rgb(h, 0.6, 0.95)
    }
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> [u8; 3] {
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - f * s), v * (1.0 - (1.0 - f) * s));
    let (r, g, b) = match i as i32 % 6 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

impl fmt::Display for PortType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A Rust type that can travel along a wire of port type [`PortValue::PORT`].
///
/// Values are serialised (bincode) once when produced: the bytes give the content digest used for cache keys
/// and early cutoff, and are what the disk cache stores.
pub trait PortValue: Any + Send + Sync + Serialize + DeserializeOwned {
    const PORT: PortType;
    /// A one-line human summary (counts, extents) for reports and the editor.
    fn summary(&self) -> String;
    /// Full details for JSON reports (small values only, e.g. metrics); `None` by default.
    fn details(&self) -> Option<serde_json::Value> {
        None
    }
}

/// What is known of a value without its data: port type, content digest, summary, details and size. A disk
/// cache hit gives this much without decoding anything (the evaluator keys downstream nodes on the digest and
/// loads the data only when a node that must cook, or a caller, needs it).
#[derive(Clone, Debug, PartialEq)]
pub struct OutputMeta {
    pub ty: PortType,
    pub digest: Digest,
    pub summary: Arc<str>,
    pub details: Option<Arc<serde_json::Value>>,
    /// Size of the encoding in bytes.
    pub bytes: u64,
}

/// A shared value on a wire: its port type, content digest and the data.
#[derive(Clone)]
pub struct Value {
    ty: PortType,
    digest: Digest,
    summary: Arc<str>,
    details: Option<Arc<serde_json::Value>>,
    /// Size of the encoding in bytes (what the disk cache stores).
    bytes: u64,
    data: Arc<dyn Any + Send + Sync>,
}

impl fmt::Debug for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Value({}, {}, {})", self.ty, self.digest, self.summary)
    }
}

/// Errors from encoding or decoding values.
#[derive(Debug, thiserror::Error)]
pub enum ValueError {
    #[error("cannot encode a {ty} value: {msg}")]
    Encode { ty: PortType, msg: String },
    #[error("cannot decode a {ty} value: {msg}")]
    Decode { ty: PortType, msg: String },
}

impl Value {
    /// Wrap a value, computing its digest from its encoding. Returns the encoding too (for the disk cache).
    pub fn encode<T: PortValue>(v: T) -> Result<(Value, Vec<u8>), ValueError> {
        let bytes = bincode::serialize(&v).map_err(|e| ValueError::Encode {
            ty: T::PORT,
            msg: e.to_string(),
        })?;
        let digest = Digest::of(&bytes);
        let summary: Arc<str> = v.summary().into();
        let details = v.details().map(Arc::new);
        Ok((
            Value {
                ty: T::PORT,
                digest,
                summary,
                details,
                bytes: bytes.len() as u64,
                data: Arc::new(v),
            },
            bytes,
        ))
    }

    /// Decode a value of type `T` from bytes written by [`Value::encode`].
    pub fn decode<T: PortValue>(bytes: &[u8]) -> Result<Value, ValueError> {
        let v: T = bincode::deserialize(bytes).map_err(|e| ValueError::Decode {
            ty: T::PORT,
            msg: e.to_string(),
        })?;
        let summary: Arc<str> = v.summary().into();
        let details = v.details().map(Arc::new);
        Ok(Value {
            ty: T::PORT,
            digest: Digest::of(bytes),
            summary,
            details,
            bytes: bytes.len() as u64,
            data: Arc::new(v),
        })
    }

    /// Everything but the data.
    pub fn meta(&self) -> OutputMeta {
        OutputMeta {
            ty: self.ty,
            digest: self.digest,
            summary: self.summary.clone(),
            details: self.details.clone(),
            bytes: self.bytes,
        }
    }

    /// Size of the value's encoding in bytes.
    pub fn encoded_bytes(&self) -> u64 {
        self.bytes
    }

    pub fn port_type(&self) -> PortType {
        self.ty
    }
    pub fn digest(&self) -> Digest {
        self.digest
    }
    pub fn summary(&self) -> &str {
        &self.summary
    }
    /// Full details for reports, when the type provides them.
    pub fn details(&self) -> Option<&serde_json::Value> {
        self.details.as_deref()
    }
    /// The data, if it is a `T`.
    pub fn get<T: PortValue>(&self) -> Option<&T> {
        self.data.downcast_ref::<T>()
    }
    /// The shared data, if it is a `T` (no copy).
    pub fn get_arc<T: PortValue>(&self) -> Option<Arc<T>> {
        self.data.clone().downcast::<T>().ok()
    }
}

/// A bare number on a wire.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scalar(pub f64);

impl PortValue for Scalar {
    const PORT: PortType = PortType::Scalar;
    fn summary(&self) -> String {
        format!("{}", self.0)
    }
}

/// Files written by a sink node (path and content digest of each).
#[derive(Clone, Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Files {
    pub files: Vec<(String, String)>,
}

impl PortValue for Files {
    const PORT: PortType = PortType::Files;
    fn summary(&self) -> String {
        match self.files.as_slice() {
            [] => "no files".to_string(),
            [(p, _)] => p.clone(),
            [(p, _), rest @ ..] => format!("{p} and {} more", rest.len()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_content_equal_digest() {
        let (a, ba) = Value::encode(Scalar(1.5)).unwrap();
        let (b, _) = Value::encode(Scalar(1.5)).unwrap();
        let (c, _) = Value::encode(Scalar(2.5)).unwrap();
        assert_eq!(a.digest(), b.digest());
        assert_ne!(a.digest(), c.digest());
        let d = Value::decode::<Scalar>(&ba).unwrap();
        assert_eq!(d.digest(), a.digest());
        assert_eq!(d.get::<Scalar>(), Some(&Scalar(1.5)));
        assert!(d.get::<Files>().is_none());
    }
}
